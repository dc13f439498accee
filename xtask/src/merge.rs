//! `cargo xtask merge-runs A B ... --into C`: joins the run folders of shards `0/N .. N-1/N` of one
//! stage into one run, which `reproduce-paper --run C` then continues.
//!
//! The shards must agree on the paper, the resolved config and the commit, cover every index once,
//! and hold the same done stages before the sharded one; each difference is an error that names
//! it. The merged stage gets the `done.json` an unsharded run would have written, so its hash
//! chain (and every later stage) is the same as if no sharding had happened.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};

use crate::papers::PaperName;
use crate::pipeline::{
    Paper, RunHeader, StageEnv, finish_stage, read_done, read_run_file, stage_folder, stage_hashes,
};
use crate::profile::{self, Source};
use crate::run_dir::RunDir;

/// Merges the shard runs `sources` into `into`; returns the merged folder.
pub(crate) fn merge_runs(sources: &[PathBuf], into: &Path) -> anyhow::Result<PathBuf> {
    if sources.is_empty() {
        bail!("merge-runs: no shard folders given");
    }
    let (header, _) = read_run_file(&sources[0])?;
    let paper = PaperName::from_name(&header.paper)
        .ok_or_else(|| anyhow!("{}: unknown paper `{}`", sources[0].display(), header.paper))?;
    crate::with_paper!(paper, P => merge_typed::<P>(sources, into))
}

fn merge_typed<P: Paper>(sources: &[PathBuf], into: &Path) -> anyhow::Result<PathBuf> {
    // Every shard's header and config.
    let mut shards: Vec<(RunHeader, P::Config, serde_json::Value, PathBuf)> = Vec::new();
    for dir in sources {
        let (header, value) = read_run_file(dir)?;
        let name = format!("{}/config.toml", dir.display());
        let config: P::Config = profile::resolve(Source::Resolved { name, value }, &[], None)?;
        let json = serde_json::to_value(&config)?;
        shards.push((header, config, json, dir.clone()));
    }
    let (first_header, config, first_json, _) = &shards[0];
    let count = first_header
        .shard
        .ok_or_else(|| anyhow!("{} is not a shard run", sources[0].display()))?
        .count();
    let mut indexes = BTreeMap::new();
    for (header, _, json, dir) in &shards {
        if header.paper != first_header.paper {
            bail!(
                "{} is {}, {} is {}",
                dir.display(),
                header.paper,
                sources[0].display(),
                first_header.paper
            );
        }
        if json != first_json {
            bail!(
                "{} and {} have different configs: {}",
                dir.display(),
                sources[0].display(),
                first_difference(first_json, json, "")
            );
        }
        if header.commit != first_header.commit {
            bail!(
                "{} ran commit {}, {} ran {}",
                dir.display(),
                header.commit,
                sources[0].display(),
                first_header.commit
            );
        }
        let shard = header.shard.ok_or_else(|| anyhow!("{} is not a shard run", dir.display()))?;
        if shard.count() != count {
            bail!("{} is shard {shard}, the others are of {count}", dir.display());
        }
        if let Some(other) = indexes.insert(shard.index(), dir.clone()) {
            bail!("{} and {} are both shard {shard}", other.display(), dir.display());
        }
    }
    if indexes.len() as u32 != count {
        let missing: Vec<String> = (0..count)
            .filter(|i| !indexes.contains_key(i))
            .map(|i| format!("{i}/{count}"))
            .collect();
        bail!("shards {} are missing", missing.join(", "));
    }
    let ordered: Vec<PathBuf> = indexes.into_values().collect();

    // The sharded stage: the first shardable one, done as a shard in every source.
    let stages = P::stages();
    let hashes = stage_hashes::<P>(config)?;
    let (index, stage) = stages
        .iter()
        .enumerate()
        .find(|(_, s)| s.sharding == crate::pipeline::Sharding::Runs)
        .ok_or_else(|| anyhow!("{} has no shardable stage", P::NAME))?;
    let folder = stage_folder(index, stage.name);
    for dir in &ordered {
        for (i, earlier) in stages[..index].iter().enumerate() {
            let d = read_done(&dir.join("stages").join(stage_folder(i, earlier.name)))?;
            if d.map(|d| d.hash) != Some(hashes[i].full.clone()) {
                bail!(
                    "{}: stage {} is not done with this config",
                    dir.display(),
                    stage_folder(i, earlier.name)
                );
            }
        }
        let d = read_done(&dir.join("stages").join(&folder))?;
        match d {
            Some(d) if d.hash == hashes[index].full && d.shard.is_some() => {}
            _ => bail!("{}: its shard of stage {folder} is not done", dir.display()),
        }
    }
    let merge = stage.merge.ok_or_else(|| anyhow!("stage {folder} cannot be merged"))?;

    // The merged run: a new folder, or the base run the shards continued.
    let run = if into.join("config.toml").exists() {
        let (header, value) = read_run_file(into)?;
        let base: P::Config = profile::resolve(
            Source::Resolved { name: format!("{}/config.toml", into.display()), value },
            &[],
            None,
        )?;
        if header.paper != P::NAME || serde_json::to_value(&base)? != *first_json {
            bail!("{} is not a run of the shards' paper and config", into.display());
        }
        RunDir::open(into)?
    } else {
        if let Some(parent) = into.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        std::fs::create_dir(into).with_context(|| format!("creating {}", into.display()))?;
        let run = RunDir::open(into)?;
        for (i, earlier) in stages[..index].iter().enumerate() {
            let name = stage_folder(i, earlier.name);
            copy_dir(&ordered[0].join("stages").join(&name), &into.join("stages").join(&name))?;
        }
        run
    };
    let header = RunHeader { shard: None, ..first_header.clone() };
    // Typed, as the pipeline writes it (a JSON detour has no TOML form for an absent option).
    let file =
        toml::to_string(&crate::pipeline::RunFile { run: header.clone(), config: config.clone() })
            .context("serialising config.toml")?;
    run.write("config.toml", file.as_bytes())?;
    let dir = into.join("stages").join(&folder);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let inputs = stage
        .inputs
        .iter()
        .map(|name| {
            let i = stages.iter().position(|s| s.name == *name).unwrap_or(0);
            (*name, into.join("stages").join(stage_folder(i, name)))
        })
        .collect();
    let shard_dirs: Vec<PathBuf> = ordered.iter().map(|d| d.join("stages").join(&folder)).collect();
    let usage = crate::machine::Usage::start();
    let start = Instant::now();
    let mut progress = |_| {};
    let mut env =
        StageEnv::new(dir.clone(), inputs, excavo_sim::stage::Shard::WHOLE, &mut progress);
    let mut output =
        merge(config, &shard_dirs, &mut env).with_context(|| format!("merging stage {folder}"))?;
    let mut shard_wall = 0.0;
    for d in &shard_dirs {
        shard_wall += read_done(d)?.map_or(0.0, |d| d.wall_s);
    }
    output.counts.insert("shards".into(), f64::from(count));
    output.counts.insert("shards_wall_s".into(), shard_wall);
    finish_stage(&dir, &folder, output, &hashes[index], start, usage, &header.commit, None)?;
    tracing::info!(into = %into.display(), stage = %folder, shards = count, "shards merged");
    Ok(into.to_path_buf())
}

/// The first key path where two JSON trees differ, with both values.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> String {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                match y.get(k) {
                    Some(vb) if vb == va => {}
                    Some(vb) => return first_difference(va, vb, &p),
                    None => return format!("`{p}` only in the first"),
                }
            }
            for k in y.keys() {
                if !x.contains_key(k) {
                    return format!("`{path}.{k}` only in the second");
                }
            }
            format!("`{path}`")
        }
        _ => format!("`{path}`: {a} vs {b}"),
    }
}

/// Copies a folder tree (stage outputs are plain files).
fn copy_dir(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for entry in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.file_type()?.is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target)
                .with_context(|| format!("copying {}", entry.path().display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_are_named_by_their_key_path() {
        let a = serde_json::json!({"collect": {"seed": 1, "n": 2}});
        let b = serde_json::json!({"collect": {"seed": 2, "n": 2}});
        assert_eq!(first_difference(&a, &b, ""), "`collect.seed`: 1 vs 2");
    }
}
