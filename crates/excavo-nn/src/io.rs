//! Weights in safetensors with PyTorch's `state_dict` names, so they move both ways.
//!
//! Loading is strict, like `load_state_dict(strict=True)`: every tensor the model has must be
//! present with its exact shape and dtype, and the file may hold nothing else; and it is all or
//! nothing: a file that does not fit leaves the model untouched. Names can be mapped both ways
//! ([`load_mapped`], [`to_bytes_mapped`]) for files whose layout differs from ours (an
//! `nn.Sequential`). Writes are atomic.
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic, clippy::indexing_slicing)]

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::module::{Buffer, BufferMut, Module};
use crate::{Error, Result};

/// Every parameter and buffer of `model` as `(name, dtype, shape, little-endian bytes)`.
pub fn state_dict(model: &dyn Module) -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let mut out = Vec::new();
    model.visit_params("", &mut |name, p| {
        let bytes = p.value.data().iter().flat_map(|x| x.to_le_bytes()).collect();
        out.push((name.to_string(), Dtype::F32, p.value.shape().to_vec(), bytes));
    });
    model.visit_buffers("", &mut |name, b| match b {
        Buffer::F32(t) => {
            let bytes = t.data().iter().flat_map(|x| x.to_le_bytes()).collect();
            out.push((name.to_string(), Dtype::F32, t.shape().to_vec(), bytes));
        }
        Buffer::I64(v) => {
            out.push((name.to_string(), Dtype::I64, vec![], v.to_le_bytes().to_vec()))
        }
    });
    out
}

/// Serialises `model` (names prefixed by `prefix`), `extra` f32 tensors and string `metadata`
/// to safetensors bytes.
pub fn to_bytes(
    model: &dyn Module,
    prefix: &str,
    metadata: &BTreeMap<String, String>,
    extra: &[(String, Vec<usize>, Vec<f32>)],
) -> Result<Vec<u8>> {
    to_bytes_mapped(model, &|name| format!("{prefix}{name}"), metadata, extra)
}

/// Serialises `model` with each tensor stored as `key(name)` (the inverse of
/// [`load_mapped`]'s key), `extra` f32 tensors and string `metadata`, to safetensors bytes.
pub fn to_bytes_mapped(
    model: &dyn Module,
    key: &dyn Fn(&str) -> String,
    metadata: &BTreeMap<String, String>,
    extra: &[(String, Vec<usize>, Vec<f32>)],
) -> Result<Vec<u8>> {
    let mut tensors = state_dict(model);
    for t in &mut tensors {
        t.0 = key(&t.0);
    }
    for (name, shape, data) in extra {
        tensors.push((
            name.clone(),
            Dtype::F32,
            shape.clone(),
            data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ));
    }
    let mut views = Vec::with_capacity(tensors.len());
    for (name, dtype, shape, bytes) in &tensors {
        let view = TensorView::new(*dtype, shape.clone(), bytes)
            .map_err(|source| Error::SafeTensors { path: name.into(), source })?;
        views.push((name.clone(), view));
    }
    let mut meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    let sums = tensors.iter().map(|(n, d, s, b)| (n.as_str(), *d, s.as_slice(), b.as_slice()));
    meta.insert(DIGEST_KEY.to_string(), digest(sums));
    safetensors::serialize(views, Some(meta))
        .map_err(|source| Error::SafeTensors { path: "<memory>".into(), source })
}

/// The metadata key of a file's digest: SHA-256 over every tensor's name, dtype, shape and
/// bytes in name order, so that a flipped byte anywhere in the data (the format has no checksum
/// of its own) is an error on load rather than a silently different model.
pub const DIGEST_KEY: &str = "excavo.digest";

/// `sha256:<hex>` of `tensors` in name order.
fn digest<'a>(tensors: impl Iterator<Item = (&'a str, Dtype, &'a [usize], &'a [u8])>) -> String {
    use sha2::Digest as _;
    let mut sorted: Vec<_> = tensors.collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let mut hash = sha2::Sha256::new();
    for (name, dtype, shape, bytes) in sorted {
        // Lengths first, so that no two different files hash the same stream.
        hash.update((name.len() as u64).to_le_bytes());
        hash.update(name.as_bytes());
        hash.update(format!("{dtype:?}").as_bytes());
        hash.update((shape.len() as u64).to_le_bytes());
        for d in shape {
            hash.update((*d as u64).to_le_bytes());
        }
        hash.update((bytes.len() as u64).to_le_bytes());
        hash.update(bytes);
    }
    let hex: String = hash.finalize().iter().map(|b| format!("{b:02x}")).collect();
    format!("sha256:{hex}")
}

/// Parses safetensors `bytes` (read from `path`) into its tensors and its metadata, and checks
/// the digest ([`DIGEST_KEY`]): a file whose tensors do not match it is
/// [`Error::CorruptFile`]. A file without one (written before digests, or by another program)
/// is parsed unchecked, with a warning.
pub fn parse<'a>(
    bytes: &'a [u8],
    path: &Path,
) -> Result<(SafeTensors<'a>, BTreeMap<String, String>)> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|source| Error::SafeTensors { path: path.to_path_buf(), source })?;
    let meta = metadata_of(bytes, path)?;
    let Some(expected) = meta.get(DIGEST_KEY) else {
        tracing::warn!(file = %path.display(), "no digest in the file's metadata: its data cannot be checked");
        return Ok((st, meta));
    };
    let tensors = st.tensors();
    let found = digest(tensors.iter().map(|(n, v)| (n.as_str(), v.dtype(), v.shape(), v.data())));
    if &found != expected {
        return Err(Error::CorruptFile {
            path: path.to_path_buf(),
            reason: format!("its tensors hash to {found}, its metadata says {expected}"),
        });
    }
    Ok((st, meta))
}

/// Writes `bytes` to `path` atomically: a temporary file with a random name in the same folder,
/// fsynced and renamed over `path`, then the folder fsynced (the `atomic-write-file` crate, the
/// one helper behind every file excavo writes). A crash leaves the old file or the new one, never
/// a mixture, and two writers never share a temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write as _;
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let mut file = atomic_write_file::AtomicWriteFile::open(path).map_err(io)?;
    file.write_all(bytes).map_err(io)?;
    file.commit().map_err(io)
}

/// Saves `model` to `path` (safetensors, PyTorch names), atomically.
pub fn save(model: &dyn Module, path: &Path, metadata: &BTreeMap<String, String>) -> Result<()> {
    let bytes = to_bytes(model, "", metadata, &[])?;
    write_atomic(path, &bytes)
}

/// Loads `path` into `model` strictly; returns the file's metadata.
pub fn load(model: &mut dyn Module, path: &Path) -> Result<BTreeMap<String, String>> {
    let bytes =
        std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let (st, meta) = parse(&bytes, path)?;
    load_from(model, &st, "")?;
    Ok(meta)
}

/// The metadata of the safetensors file at `path`, without loading its tensors (to check what
/// a file holds before building the model it needs).
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    let bytes =
        std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    metadata_of(&bytes, path)
}

fn metadata_of(bytes: &[u8], path: &Path) -> Result<BTreeMap<String, String>> {
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|source| Error::SafeTensors { path: path.to_path_buf(), source })?;
    Ok(meta.metadata().clone().unwrap_or_default().into_iter().collect())
}

/// Loads the model's tensors from a parsed file, each stored as `prefix` + its name; strict
/// among the file's names that start with `prefix` (other names are left alone).
pub fn load_from(model: &mut dyn Module, st: &SafeTensors<'_>, prefix: &str) -> Result<()> {
    load_mapped(model, st, &|name| format!("{prefix}{name}"), &|name| name.starts_with(prefix))
}

/// Loads the model's tensors from a parsed file under other names: the tensor the model calls
/// `name` is the file's `key(name)` (e.g. PyTorch's `nn.Sequential` numbering, see
/// [`crate::layers::Mlp::sequential_names`]). Strict: every tensor of the model must be there with
/// its exact shape and dtype, and every file tensor `owns` claims must be one of the model's.
///
/// All or nothing: the whole file is read and checked first, and the model is changed only when
/// everything fits, so an error leaves it exactly as it was.
pub fn load_mapped(
    model: &mut dyn Module,
    st: &SafeTensors<'_>,
    key: &dyn Fn(&str) -> String,
    owns: &dyn Fn(&str) -> bool,
) -> Result<()> {
    // Pass 1, read-only: every value, checked, in visiting order.
    let mut known = Vec::new();
    let mut params: Vec<Vec<f32>> = Vec::new();
    let mut result = Ok(());
    model.visit_params("", &mut |name, p| {
        let full = key(name);
        if result.is_ok() {
            match read_f32(st, &full, p.value.shape()) {
                Ok(data) => params.push(data),
                Err(e) => result = Err(e),
            }
        }
        known.push(full);
    });
    let mut buffers: Vec<Loaded> = Vec::new();
    model.visit_buffers("", &mut |name, b| {
        let full = key(name);
        if result.is_ok() {
            let loaded = match b {
                Buffer::F32(t) => read_f32(st, &full, t.shape()).map(Loaded::F32),
                Buffer::I64(_) => read_i64(st, &full).map(Loaded::I64),
            };
            match loaded {
                Ok(l) => buffers.push(l),
                Err(e) => result = Err(e),
            }
        }
        known.push(full);
    });
    result?;
    for name in st.names() {
        if owns(name) && !known.iter().any(|k| k == name) {
            return Err(Error::UnexpectedTensor { name: name.to_string() });
        }
    }
    // Pass 2: everything fits; write it in the same order.
    let mut params = params.into_iter();
    model.visit_params_mut("", &mut |_, p| {
        if let Some(data) = params.next() {
            p.value.data_mut().copy_from_slice(&data);
        }
    });
    let mut buffers = buffers.into_iter();
    model.visit_buffers_mut("", &mut |_, b| match (b, buffers.next()) {
        (BufferMut::F32(t), Some(Loaded::F32(data))) => t.data_mut().copy_from_slice(&data),
        (BufferMut::I64(v), Some(Loaded::I64(x))) => *v = x,
        _ => {}
    });
    Ok(())
}

/// A buffer read in pass 1 of [`load_mapped`].
enum Loaded {
    F32(Vec<f32>),
    I64(i64),
}

fn read_f32(st: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let view = st.tensor(name).map_err(|_| Error::MissingTensor { name: name.to_string() })?;
    if view.dtype() != Dtype::F32 || view.shape() != shape {
        return Err(Error::TensorMismatch {
            name: name.to_string(),
            expected: format!("F32 {shape:?}"),
            found: format!("{:?} {:?}", view.dtype(), view.shape()),
        });
    }
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|c| <[u8; 4]>::try_from(c).map(f32::from_le_bytes).unwrap_or(f32::NAN))
        .collect())
}

fn read_i64(st: &SafeTensors<'_>, name: &str) -> Result<i64> {
    let view = st.tensor(name).map_err(|_| Error::MissingTensor { name: name.to_string() })?;
    let data = view.data();
    match (view.dtype(), <[u8; 8]>::try_from(data)) {
        (Dtype::I64, Ok(bytes)) if view.shape().iter().product::<usize>() == 1 => {
            Ok(i64::from_le_bytes(bytes))
        }
        _ => Err(Error::TensorMismatch {
            name: name.to_string(),
            expected: "I64 scalar".into(),
            found: format!("{:?} {:?}", view.dtype(), view.shape()),
        }),
    }
}

/// Reads an f32 tensor of any shape by name (fixtures, checkpoints' extra state).
pub fn read_tensor(st: &SafeTensors<'_>, name: &str) -> Result<crate::Tensor> {
    let view = st.tensor(name).map_err(|_| Error::MissingTensor { name: name.to_string() })?;
    let shape = view.shape().to_vec();
    let data = read_f32(st, name, &shape)?;
    crate::Tensor::from_vec(&shape, data)
}

/// Serde helpers storing `f32` vectors as their `u32` bit patterns, so that a JSON checkpoint
/// restores every value exactly (NaN payloads and signed zeros included) without relying on
/// decimal round trips.
pub mod f32_bits {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serialises `v` as bit patterns.
    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> std::result::Result<S::Ok, S::Error> {
        v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>().serialize(s)
    }

    /// Reads bit patterns back.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<f32>, D::Error> {
        Ok(Vec::<u32>::deserialize(d)?.into_iter().map(f32::from_bits).collect())
    }
}
