//! What every pipeline stage shares, whichever crate it lives in: the progress it reports, the
//! shard of its work it does, and atomic file writes.
//!
//! A stage (collect, train, evaluate) is a library function of the crate of its algorithm
//! family, `fn(&Config, inputs, &mut dyn FnMut(Progress)) -> Result<Output>`: it takes explicit
//! paths and values, writes only the files it is given, reports progress through the callback
//! and returns a serialisable summary. `cargo xtask reproduce-paper` sequences stages and owns
//! the run folder; a crate user can call the same functions from Rust.

use std::fmt;
use std::io::Write as _;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// How far a stage (or a trainer inside one) is, handed to its progress callback.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// Units done.
    pub done: u64,
    /// Units planned.
    pub total: u64,
    /// What a unit is (`samples`, `trajectories`, `env steps`, `epochs`).
    pub unit: &'static str,
    /// A running figure worth showing beside the bar (e.g. `("return", 12.5)`).
    pub metric: Option<(&'static str, f64)>,
}

impl Progress {
    /// `done` of `total` `unit`s, without a metric.
    pub fn new(done: u64, total: u64, unit: &'static str) -> Self {
        Self { done, total, unit, metric: None }
    }
}

/// The part of a stage's independent units one process does: unit `u` belongs to shard
/// `u % count == index`. [`Shard::WHOLE`] does everything.
///
/// Written `index/count` (`0/4` .. `3/4`), as `--shard` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Shard {
    index: u32,
    count: u32,
}

impl Shard {
    /// All units in one process.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`; `count` must be at least 1 and `index` below it.
    pub fn new(index: u32, count: u32) -> Result<Self> {
        if count == 0 || index >= count {
            return Err(Error::invalid_config(
                "shard",
                format!("`{index}/{count}`: need a count >= 1 and an index below it"),
            ));
        }
        Ok(Self { index, count })
    }

    /// This shard's index.
    pub fn index(self) -> u32 {
        self.index
    }

    /// How many shards there are.
    pub fn count(self) -> u32 {
        self.count
    }

    /// Whether this is [`Shard::WHOLE`].
    pub fn is_whole(self) -> bool {
        self.count == 1
    }

    /// Whether unit `unit` is this shard's.
    pub fn owns(self, unit: usize) -> bool {
        unit % self.count as usize == self.index as usize
    }

    /// How many of `n` units are this shard's.
    pub fn len_of(self, n: usize) -> usize {
        (0..n).filter(|&u| self.owns(u)).count()
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let bad =
            || Error::invalid_config("shard", format!("`{s}` is not `index/count` (e.g. `0/4`)"));
        let (index, count) = s.split_once('/').ok_or_else(bad)?;
        let index = index.trim().parse::<u32>().map_err(|_| bad())?;
        let count = count.trim().parse::<u32>().map_err(|_| bad())?;
        Self::new(index, count)
    }
}

impl TryFrom<String> for Shard {
    type Error = Error;

    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<Shard> for String {
    fn from(s: Shard) -> String {
        s.to_string()
    }
}

/// Writes `bytes` to `path` atomically: a temporary file with a random name beside it, fsynced
/// and renamed over `path`, the folder fsynced (the `atomic-write-file` crate). A crash leaves
/// the old file or the new one; concurrent writers never share a temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut file = create_atomic(path)?;
    file.write_all(bytes).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    file.commit().map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

/// A file that appears at `path` only when committed (for streamed writes such as logs); dropped
/// uncommitted, it vanishes and an older file at `path` is left as it was.
pub fn create_atomic(path: &Path) -> Result<atomic_write_file::AtomicWriteFile> {
    atomic_write_file::AtomicWriteFile::open(path)
        .map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

/// Writes `value` as pretty JSON to `path`, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_vec_pretty(value).map_err(|source| Error::BadMessage {
        topic: path.display().to_string(),
        index: 0,
        source,
    })?;
    write_atomic(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_partition_the_units() {
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!((s.index(), s.count()), (1, 3));
        assert_eq!(s.to_string(), "1/3");
        let owned: Vec<usize> = (0..8).filter(|&u| s.owns(u)).collect();
        assert_eq!(owned, [1, 4, 7]);
        assert_eq!(s.len_of(8), 3);
        for bad in ["3/2", "0/0", "1", "a/2", "-1/2", "2/2", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        assert!(Shard::WHOLE.is_whole() && (0..5).all(|u| Shard::WHOLE.owns(u)));
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(json, "\"1/3\"");
        assert!(serde_json::from_str::<Shard>("\"4/3\"").is_err());
    }

    #[test]
    fn atomic_writes_replace_whole_files() {
        let dir = std::env::temp_dir().join(format!("excavo-stage-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.json");
        write_atomic(&path, b"old").unwrap();
        let file = create_atomic(&path).unwrap();
        drop(file); // never committed: the old contents stay
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        write_json(&path, &[1, 2]).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "[\n  1,\n  2\n]");
        let leftovers = std::fs::read_dir(&dir).unwrap().count();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(leftovers, 1, "no temporary files are left behind");
    }
}
