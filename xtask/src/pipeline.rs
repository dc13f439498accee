//! The stage pipeline every paper plugs into: a paper is a config type, an ordered list of
//! stages (each calling one library function) and a report; this module resolves the config,
//! owns the run folder, runs the stages that are not done, and renders the report.
//!
//! A stage is done when its folder holds a `done.json` whose hash matches: the hash covers the
//! stage's name, the part of the config it reads, and the hashes of the stages it reads from, so a
//! changed config reruns that stage and everything after it, and nothing else. `done.json` is
//! written last (atomically); a killed stage leaves none and runs again, resuming from what it
//! left (training checkpoints, finished evaluation trials) when its hash is unchanged
//! (`started.json`), or from scratch when it changed.
//!
//! Sharding ([`Sharding`]): a stage whose units are independent runs with `--shard i/N` on its
//! share of the units and the run stops after it; `merge-runs` ([`crate::merge`]) joins the
//! shards into one run that continues where they left off. A later stage with expensive units
//! shards in place instead: `--shard i/N --run R` does its share inside `R`, and `--run R`
//! finishes it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use excavo_sim::stage::{Progress, Shard};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::profile::{self, Profile, Source};
use crate::report::Section;
use crate::run_dir::RunDir;

/// Version of the run-folder layout; a folder of another version is refused, never reused.
pub(crate) const RUN_FORMAT: u32 = 1;

/// One stage of a paper's pipeline.
pub(crate) struct Stage<C> {
    /// Its name (the folder is `stages/<NN>-<name>`).
    pub(crate) name: &'static str,
    /// The stages whose outputs it reads.
    pub(crate) inputs: &'static [&'static str],
    /// Whether and how `--shard` splits its units.
    pub(crate) sharding: Sharding,
    /// The part of the config it depends on (hashed).
    pub(crate) config: fn(&C) -> anyhow::Result<serde_json::Value>,
    /// Runs it: one library call.
    pub(crate) run: fn(&C, &mut StageEnv<'_>) -> anyhow::Result<StageOutput>,
    /// Joins the shards' outputs (their stage folders, in shard order) into this run's.
    pub(crate) merge: Option<MergeFn<C>>,
    /// JSON pointers into the config part whose change does not invalidate the units the
    /// stage finished (left out of the hash in `started.json`). A stage of resumable units
    /// whose count is a setting (Dyna rounds) names the count, so that a larger count
    /// continues from the units done instead of moving them to `superseded/` and starting over.
    pub(crate) resume_ignores: &'static [&'static str],
}

/// How a stage's independent units are split over workers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Sharding {
    /// Not at all.
    None,
    /// `--shard i/N` on a new run: each shard is its own run folder that computes the stages
    /// before this one, does its share and stops; `merge-runs` joins the shards' folders.
    Runs,
    /// `--shard i/N --run R` once the stages before this one are done in `R`: each shard does
    /// its share of the units inside `R` itself (every unit in its own folder, resumable) and
    /// stops without finishing the stage; `--run R` without `--shard` then finishes it from the
    /// units done. For expensive units (training runs) after a shared, merged stage.
    InPlace,
}

/// A stage's merge: the shards' stage folders, in shard order, into this run's.
pub(crate) type MergeFn<C> = fn(&C, &[PathBuf], &mut StageEnv<'_>) -> anyhow::Result<StageOutput>;

/// A stage's hashes: of its config part, of everything it depends on, and its inputs' hashes.
pub(crate) struct StageHash {
    /// Hash of the config part alone.
    pub(crate) config: String,
    /// The stage's hash (config part, name and inputs).
    pub(crate) full: String,
    /// The same over the config part without the stage's `resume_ignores`: what a rerun must
    /// match to keep the stage folder's finished units.
    pub(crate) resume: String,
    /// The inputs' full hashes, by stage name.
    pub(crate) inputs: BTreeMap<String, String>,
}

/// What a stage hands back: its summary (`summary.json`, read by the report) and counts for
/// `done.json`.
pub(crate) struct StageOutput {
    /// Deterministic for the config: no wall-clock figures.
    pub(crate) summary: serde_json::Value,
    /// Counts of what it did (samples, trajectories, ...).
    pub(crate) counts: BTreeMap<String, f64>,
}

impl StageOutput {
    /// An output from a serialisable summary and counts.
    pub(crate) fn new<T: Serialize>(summary: &T, counts: &[(&str, f64)]) -> anyhow::Result<Self> {
        Ok(Self {
            summary: serde_json::to_value(summary)?,
            counts: counts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        })
    }
}

/// What a stage's function gets: its folder, its inputs' folders, its shard and a progress sink.
pub(crate) struct StageEnv<'a> {
    /// The stage's own folder (exists).
    pub(crate) dir: PathBuf,
    /// The folders of the stages it reads, by name.
    pub(crate) inputs: BTreeMap<&'static str, PathBuf>,
    /// The part of its units to do.
    pub(crate) shard: Shard,
    progress: &'a mut dyn FnMut(Progress),
}

impl<'a> StageEnv<'a> {
    /// The environment of a stage working in `dir`.
    pub(crate) fn new(
        dir: PathBuf,
        inputs: BTreeMap<&'static str, PathBuf>,
        shard: Shard,
        progress: &'a mut dyn FnMut(Progress),
    ) -> Self {
        Self { dir, inputs, shard, progress }
    }

    /// A progress sink for a library call.
    pub(crate) fn sink(&mut self) -> &mut dyn FnMut(Progress) {
        self.progress
    }

    /// A file in the stage's folder.
    pub(crate) fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// The declared inputs, for the log.
    fn describe_inputs(&self) -> String {
        self.inputs.keys().copied().collect::<Vec<_>>().join(", ")
    }
}

/// A paper's pipeline.
pub(crate) trait Paper: 'static {
    /// Its resolved config (the `[config]` table of `config.toml`).
    type Config: Serialize + DeserializeOwned + Clone;
    /// Its name (`egli-m545`).
    const NAME: &'static str;
    /// Its title in reports.
    const TITLE: &'static str;
    /// The text of a built-in profile.
    fn profile(profile: Profile) -> &'static str;
    /// Rejects configs that would make a stage hang, panic or misbehave.
    fn validate(config: &Self::Config) -> anyhow::Result<()>;
    /// The stages, in order.
    fn stages() -> Vec<Stage<Self::Config>>;
    /// The report section, from the stages' outputs.
    fn report(view: &RunView<'_, Self::Config>) -> anyhow::Result<Section>;
}

/// `config.toml`'s `[run]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RunHeader {
    /// [`RUN_FORMAT`] of the folder.
    pub(crate) format: u32,
    /// The paper.
    pub(crate) paper: String,
    /// The profile the config started from.
    pub(crate) profile: Profile,
    /// The config file that replaced the profile (`--config`), if one did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) config_file: Option<String>,
    /// `git rev-parse HEAD` when the run was made (or last resumed).
    pub(crate) commit: String,
    /// Whether the tree had uncommitted changes.
    pub(crate) dirty: bool,
    /// Versions of the crates that ran.
    pub(crate) versions: BTreeMap<String, String>,
    /// The shard this run does, if it is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) shard: Option<Shard>,
}

/// `config.toml`: the run's header and its resolved config.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RunFile<C> {
    /// `[run]`.
    pub(crate) run: RunHeader,
    /// `[config]`.
    pub(crate) config: C,
}

/// A stage's `done.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Done {
    /// [`RUN_FORMAT`].
    pub(crate) format: u32,
    /// `NN-name`.
    pub(crate) stage: String,
    /// Hash of the stage's name, config part and inputs' hashes.
    pub(crate) hash: String,
    /// Hash of the config part alone.
    pub(crate) config_hash: String,
    /// The inputs' hashes.
    pub(crate) inputs: BTreeMap<String, String>,
    /// Set when only a shard of the units was done.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) shard: Option<Shard>,
    /// Wall time (s).
    pub(crate) wall_s: f64,
    /// CPU time of the process over the stage, all threads (s).
    pub(crate) cpu_s: f64,
    /// Peak resident memory during the stage (MB), where the OS reports it.
    pub(crate) peak_rss_mb: Option<f64>,
    /// What the stage counted.
    pub(crate) counts: BTreeMap<String, f64>,
    /// The commit that ran it.
    pub(crate) commit: String,
}

/// Reads a stage's `done.json`; a missing file is `None`, a corrupt one an error.
pub(crate) fn read_done(dir: &Path) -> anyhow::Result<Option<Done>> {
    let path = dir.join("done.json");
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let done: Done = serde_json::from_slice(&bytes).with_context(|| {
        format!("{} is corrupt (delete the stage folder to run it again)", path.display())
    })?;
    if done.format != RUN_FORMAT {
        bail!("{}: run format {} (this excavo writes {RUN_FORMAT})", path.display(), done.format);
    }
    Ok(Some(done))
}

/// A finished (or partly finished) run as the report sees it.
pub(crate) struct RunView<'a, C> {
    /// The run folder.
    pub(crate) root: &'a Path,
    /// The resolved config.
    pub(crate) config: &'a C,
    /// Each stage's folder, by name.
    pub(crate) stage_dirs: BTreeMap<&'static str, PathBuf>,
}

impl<C> RunView<'_, C> {
    /// Stage `name`'s summary, parsed.
    pub(crate) fn summary<T: DeserializeOwned>(&self, name: &str) -> anyhow::Result<T> {
        let path = self.stage_dir(name)?.join("summary.json");
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
    }

    /// Stage `name`'s folder.
    pub(crate) fn stage_dir(&self, name: &str) -> anyhow::Result<&Path> {
        self.stage_dirs
            .get(name)
            .map(PathBuf::as_path)
            .ok_or_else(|| anyhow!("no stage `{name}` in this pipeline"))
    }

    /// Stage `name`'s wall time (s), from its `done.json` (`None` while it has not run).
    pub(crate) fn stage_wall_s(&self, name: &str) -> Option<f64> {
        let dir = self.stage_dir(name).ok()?;
        read_done(dir).ok().flatten().map(|d| d.wall_s)
    }

    /// Where figures go (`figures/`, created).
    pub(crate) fn figures_dir(&self) -> anyhow::Result<PathBuf> {
        let dir = self.root.join("figures");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(dir)
    }
}

/// Where a paper's run goes.
pub(crate) enum Target {
    /// A new folder under this runs folder.
    New(PathBuf),
    /// This folder: resumed when it holds a run, created (parent must exist) otherwise.
    At(PathBuf),
}

/// Everything `reproduce-paper` takes besides the paper.
#[derive(Clone, Debug, Default)]
pub(crate) struct RunOptions {
    /// The profile (new runs; defaults to quick).
    pub(crate) profile: Option<Profile>,
    /// A TOML config replacing the profile.
    pub(crate) config_file: Option<PathBuf>,
    /// `--set key=value` overrides.
    pub(crate) sets: Vec<String>,
    /// `--seed`: every stage's seed.
    pub(crate) seed: Option<u64>,
    /// `--shard i/N`.
    pub(crate) shard: Option<Shard>,
    /// Stop after this stage (the `collect` command).
    pub(crate) until: Option<String>,
}

/// How a paper's run ended.
#[derive(Debug)]
pub(crate) struct Outcome {
    /// Its folder.
    pub(crate) root: PathBuf,
    /// The report section, when every stage is done.
    pub(crate) section: Option<Section>,
    /// Stages run and skipped.
    pub(crate) ran: Vec<String>,
    /// Stages found done.
    pub(crate) skipped: Vec<String>,
}

/// The `NN-name` folder name of stage `index`.
pub(crate) fn stage_folder(index: usize, name: &str) -> String {
    format!("{:02}-{name}", index + 1)
}

/// Hex SHA-256 of `value`'s canonical JSON (object keys sorted by serde_json's map).
pub(crate) fn hash_json(value: &serde_json::Value) -> String {
    let bytes = serde_json::to_vec(value).unwrap_or_default();
    let digest = Sha256::digest(&bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads a run folder's `config.toml` as its header and the raw `[config]` tree.
pub(crate) fn read_run_file(root: &Path) -> anyhow::Result<(RunHeader, toml::Value)> {
    let path = root.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{} is not a run folder (no config.toml)", root.display()))?;
    let file: RunFile<toml::Value> =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if file.run.format != RUN_FORMAT {
        bail!(
            "{} was written by an incompatible excavo (run format {}, this one writes {RUN_FORMAT})",
            root.display(),
            file.run.format
        );
    }
    Ok((file.run, file.config))
}

/// The stage hashes of `config`, chaining the inputs'.
pub(crate) fn stage_hashes<P: Paper>(config: &P::Config) -> anyhow::Result<Vec<StageHash>> {
    let stages = P::stages();
    let mut by_name: BTreeMap<&str, String> = BTreeMap::new();
    let mut out = Vec::new();
    for (i, stage) in stages.iter().enumerate() {
        let part = (stage.config)(config)?;
        let config_hash = hash_json(&part);
        let mut inputs = BTreeMap::new();
        for input in stage.inputs {
            let h = by_name.get(input).ok_or_else(|| {
                anyhow!("stage `{}` reads `{input}`, which is not before it", stage.name)
            })?;
            inputs.insert(input.to_string(), h.clone());
        }
        let chained = |config: &str| {
            hash_json(&serde_json::json!({
                "format": RUN_FORMAT,
                "stage": stage_folder(i, stage.name),
                "config": config,
                "inputs": inputs,
            }))
        };
        let hash = chained(&config_hash);
        let resume = if stage.resume_ignores.is_empty() {
            hash.clone()
        } else {
            let mut kept = part.clone();
            for pointer in stage.resume_ignores {
                let (parent, key) = pointer.rsplit_once('/').unwrap_or(("", pointer));
                kept.pointer_mut(parent)
                    .and_then(|v| v.as_object_mut())
                    .and_then(|o| o.remove(key))
                    .ok_or_else(|| {
                        anyhow!("stage `{}`: no `{pointer}` to resume across", stage.name)
                    })?;
            }
            chained(&hash_json(&kept))
        };
        by_name.insert(stage.name, hash.clone());
        out.push(StageHash { config: config_hash, full: hash, resume, inputs });
    }
    Ok(out)
}

/// Resolves, validates, then runs `P` into `target`.
pub(crate) fn run_paper<P: Paper>(target: Target, opts: &RunOptions) -> anyhow::Result<Outcome> {
    // Resolve and validate everything before writing anything.
    let existing = match &target {
        Target::At(root) if root.join("config.toml").exists() => Some(root.clone()),
        _ => None,
    };
    let (config, mut header) = match &existing {
        Some(root) => {
            let (header, value) = read_run_file(root)?;
            if header.paper != P::NAME {
                bail!("{} is a {} run, not {}", root.display(), header.paper, P::NAME);
            }
            if let Some(p) = opts.profile
                && p != header.profile
            {
                bail!(
                    "{} is a {} run; --profile {} does not apply",
                    root.display(),
                    header.profile.name(),
                    p.name()
                );
            }
            if opts.config_file.is_some() {
                bail!("--config starts a new run; use --set to change a resumed one");
            }
            let source =
                Source::Resolved { name: format!("{}/config.toml", root.display()), value };
            let config: P::Config = profile::resolve(source, &opts.sets, opts.seed)?;
            (config, header)
        }
        None => {
            let profile = opts.profile.unwrap_or(Profile::Quick);
            let source = match &opts.config_file {
                Some(path) => Source::File(path),
                None => Source::Builtin {
                    name: format!("xtask/profiles/{}/{}.toml", P::NAME, profile.name()),
                    text: P::profile(profile),
                },
            };
            let config: P::Config = profile::resolve(source, &opts.sets, opts.seed)?;
            let header = RunHeader {
                format: RUN_FORMAT,
                paper: P::NAME.to_string(),
                profile,
                config_file: opts.config_file.as_ref().map(|p| p.display().to_string()),
                commit: String::new(),
                dirty: false,
                versions: BTreeMap::new(),
                shard: None,
            };
            (config, header)
        }
    };
    P::validate(&config)?;
    let stages = P::stages();
    if let Some(until) = &opts.until
        && !stages.iter().any(|s| s.name == until.as_str())
    {
        bail!("{} has no stage `{until}`", P::NAME);
    }
    // `--shard` on an existing run shards the first stage not done in it, in place.
    let in_place = opts.shard.is_some() && existing.is_some() && header.shard.is_none();
    let shard = match (opts.shard, header.shard) {
        (Some(s), Some(h)) if s != h => bail!("this run is shard {h}, not {s}"),
        (Some(s), _) | (None, Some(s)) => Some(s),
        (None, None) => None,
    };
    if shard.is_some() && !stages.iter().any(|s| s.sharding != Sharding::None) {
        bail!("{} has no shardable stage", P::NAME);
    }
    let hashes = stage_hashes::<P>(&config)?;
    if in_place && let Some(root) = &existing {
        let first = stages.iter().enumerate().find_map(|(i, s)| {
            let done = read_done(&root.join("stages").join(stage_folder(i, s.name))).ok().flatten();
            (done.is_none_or(|d| d.hash != hashes[i].full)).then_some((i, s))
        });
        match first {
            Some((_, s)) if s.sharding == Sharding::InPlace => {}
            Some((i, s)) => bail!(
                "--shard with --run shards the first stage not done, in place; here that is {},                  which does not shard in place (new shard runs: `--shard i/N` without `--run`; see                  docs/scale.md)",
                stage_folder(i, s.name)
            ),
            None => bail!("{} is finished: nothing to shard", root.display()),
        }
    }
    let (commit, dirty) = crate::machine::git_commit();
    // An in-place shard works for the run; the run itself stays whole.
    if !in_place {
        header.commit = commit;
        header.dirty = dirty;
        header.versions = crate::machine::versions();
        header.shard = shard;
    }

    let run = match (&target, &existing) {
        (_, Some(root)) if in_place => RunDir::open_shared(root)?,
        (_, Some(root)) => RunDir::open(root)?,
        (Target::New(runs), None) => {
            let name = match shard {
                Some(s) => format!("{}-{}", P::NAME, shard_suffix(s)),
                None => P::NAME.to_string(),
            };
            // A run from a config file is named after the file, not the profile it replaced.
            let label = opts.config_file.as_ref().and_then(|p| p.file_stem()).map(|stem| {
                let stem = stem.to_string_lossy();
                let prefix = format!("{}-", P::NAME);
                stem.strip_prefix(&prefix).unwrap_or(&stem).to_string()
            });
            RunDir::create(runs, &name, label.as_deref().unwrap_or(header.profile.name()))?
        }
        (Target::At(root), None) => {
            std::fs::create_dir(root).with_context(|| format!("creating {}", root.display()))?;
            RunDir::open(root)?
        }
    };
    let log = match shard.filter(|_| in_place) {
        Some(s) => format!("logs/{}.jsonl", shard_suffix(s)),
        None => "logs/run.jsonl".to_string(),
    };
    crate::logging::set_run_log(Some(&run.path(&log)?))?;
    if !in_place {
        let file = RunFile { run: header.clone(), config: config.clone() };
        run.write(
            "config.toml",
            toml::to_string(&file).context("serialising config.toml")?.as_bytes(),
        )?;
    }
    tracing::info!(paper = P::NAME, run = %run.root.display(), "run started");

    let mut outcome =
        Outcome { root: run.root.clone(), section: None, ran: Vec::new(), skipped: Vec::new() };
    let mut stage_dirs = BTreeMap::new();
    for (i, stage) in stages.iter().enumerate() {
        let folder = stage_folder(i, stage.name);
        let dir = run.root.join("stages").join(&folder);
        stage_dirs.insert(stage.name, dir.clone());
        let hash = &hashes[i];
        let done = read_done(&dir)?;
        let stage_shard = match stage.sharding {
            Sharding::Runs if !in_place => shard,
            Sharding::InPlace if in_place => shard,
            _ => None,
        };
        if let Some(d) = &done {
            if d.hash == hash.full && (d.shard == stage_shard || in_place) {
                outcome.skipped.push(folder.clone());
                tracing::info!(stage = %folder, "already done");
                if stage.sharding == Sharding::Runs && stage_shard.is_some() {
                    tracing::info!(stage = %folder, "shard done; merge the shards to continue");
                    return Ok(outcome);
                }
                if opts.until.as_deref() == Some(stage.name) {
                    return Ok(outcome);
                }
                continue;
            }
            if d.hash == hash.full && d.shard.is_some() {
                bail!(
                    "{} holds shard {} of stage {folder}; merge the shards (cargo xtask merge-runs) before continuing",
                    run.root.display(),
                    d.shard.map(|s| s.to_string()).unwrap_or_default()
                );
            }
        }
        let env_inputs = stage
            .inputs
            .iter()
            .map(|name| {
                let dir = stage_dirs.get(name).cloned().ok_or_else(|| anyhow!("input {name}"))?;
                Ok((*name, dir))
            })
            .collect::<anyhow::Result<BTreeMap<_, _>>>()?;
        if in_place && let Some(s) = stage_shard {
            mark_for_shards(&dir, &hash.resume)?;
            run_stage_body(stage, &config, &format!("{folder} (shard {s})"), dir, env_inputs, s)?;
            tracing::info!(stage = %folder, shard = %s, "in-place shard done; run without --shard to finish the stage");
            outcome.ran.push(format!("{folder} (shard {s})"));
            return Ok(outcome);
        }
        prepare_stage_dir(&dir, hash)?;
        let done = run_stage(
            stage,
            &config,
            &folder,
            dir,
            env_inputs,
            stage_shard.unwrap_or(Shard::WHOLE),
            hash,
            &header.commit,
        )?;
        tracing::info!(stage = %folder, wall_s = done.wall_s, "stage done");
        outcome.ran.push(folder.clone());
        if stage.sharding == Sharding::Runs && stage_shard.is_some() {
            tracing::info!(stage = %folder, "shard done; merge the shards to continue");
            return Ok(outcome);
        }
        if opts.until.as_deref() == Some(stage.name) {
            return Ok(outcome);
        }
    }
    let view = RunView { root: &run.root, config: &config, stage_dirs };
    let section = P::report(&view)?;
    crate::report::write_paper(&run, P::NAME, P::TITLE, &header, &section, &view)?;
    tracing::info!(paper = P::NAME, "report written");
    outcome.section = Some(section);
    Ok(outcome)
}

/// `shard-i-of-N`.
pub(crate) fn shard_suffix(s: Shard) -> String {
    format!("shard-{}-of-{}", s.index(), s.count())
}

/// Makes `dir` ready for in-place shards of `hash`: never cleared (other shards may be working
/// there), marked as this config's so that the run finishing the stage keeps what they did; a
/// folder holding another config's work is an error.
fn mark_for_shards(dir: &Path, hash: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let started = dir.join("started.json");
    match std::fs::read(&started)
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
    {
        Some(v) if v["hash"] != hash => bail!(
            "{} holds work of another config; finish or remove it before sharding",
            dir.display()
        ),
        Some(_) => Ok(()),
        None => Ok(excavo_sim::stage::write_json(&started, &serde_json::json!({ "hash": hash }))?),
    }
}

/// Makes `dir` (`<run>/stages/<folder>`) ready for a (re)run with `hash`: stale
/// `done.json`/`summary.json` go; everything else stays when the last start had the same hash
/// (so the stage can resume) and is moved to `<run>/superseded/<folder>` otherwise, replacing
/// an older copy there: a changed config reruns the stage without deleting what the previous
/// one computed (a Dyna round, a trained model).
fn prepare_stage_dir(dir: &Path, hash: &StageHash) -> anyhow::Result<()> {
    let started = dir.join("started.json");
    // A folder started before the stage had a resume part holds its full hash.
    let same = std::fs::read(&started)
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v["hash"] == hash.resume || v["hash"] == hash.full);
    if !same && dir.exists() {
        let (Some(stages), Some(folder)) = (dir.parent(), dir.file_name()) else {
            bail!("{} is not a stage folder", dir.display());
        };
        let superseded = stages.with_file_name("superseded");
        let aside = superseded.join(folder);
        if aside.exists() {
            std::fs::remove_dir_all(&aside)
                .with_context(|| format!("clearing {}", aside.display()))?;
        }
        std::fs::create_dir_all(&superseded)
            .with_context(|| format!("creating {}", superseded.display()))?;
        std::fs::rename(dir, &aside)
            .with_context(|| format!("moving {} to {}", dir.display(), aside.display()))?;
        tracing::warn!(
            stage = %dir.display(),
            kept = %aside.display(),
            "config changed: the stage reruns, its previous outputs are kept"
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for stale in ["done.json", "summary.json"] {
        let path = dir.join(stale);
        if path.exists() {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
    }
    excavo_sim::stage::write_json(&started, &serde_json::json!({ "hash": hash.resume }))?;
    Ok(())
}

/// Runs one stage with a progress bar, then writes `summary.json` and `done.json`.
#[allow(clippy::too_many_arguments)]
fn run_stage<C>(
    stage: &Stage<C>,
    config: &C,
    folder: &str,
    dir: PathBuf,
    inputs: BTreeMap<&'static str, PathBuf>,
    shard: Shard,
    hash: &StageHash,
    commit: &str,
) -> anyhow::Result<Done> {
    let usage = crate::machine::Usage::start();
    let start = Instant::now();
    let output = run_stage_body(stage, config, folder, dir.clone(), inputs, shard)?;
    let shard = (!shard.is_whole()).then_some(shard);
    finish_stage(&dir, folder, output, hash, start, usage, commit, shard)
}

/// Runs a stage's function with a progress bar (`label` names it).
fn run_stage_body<C>(
    stage: &Stage<C>,
    config: &C,
    label: &str,
    dir: PathBuf,
    inputs: BTreeMap<&'static str, PathBuf>,
    shard: Shard,
) -> anyhow::Result<StageOutput> {
    tracing::info!(stage = %label, shard = %shard, "stage started");
    let bar = crate::progress_bar(0, "{msg} {bar:40} {pos}/{len} {prefix} ({eta})")
        .with_message(label.to_string());
    let mut last_logged = 0u64;
    let mut progress = |p: Progress| {
        bar.set_length(p.total);
        bar.set_position(p.done);
        bar.set_prefix(match p.metric {
            Some((name, v)) => format!("{} {name} {v:.3}", p.unit),
            None => p.unit.to_string(),
        });
        // One log line per tenth of the work.
        let tenth = (p.total / 10).max(1);
        if p.done / tenth > last_logged / tenth || p.done == p.total {
            last_logged = p.done;
            tracing::debug!(stage = %label, done = p.done, total = p.total, unit = p.unit, "progress");
        }
    };
    let mut env = StageEnv { dir, inputs, shard, progress: &mut progress };
    tracing::debug!(stage = %label, inputs = %env.describe_inputs(), "inputs");
    let output = (stage.run)(config, &mut env).with_context(|| format!("stage {label}"))?;
    bar.finish_and_clear();
    Ok(output)
}

/// Writes a finished stage's `summary.json`, then its `done.json`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish_stage(
    dir: &Path,
    folder: &str,
    output: StageOutput,
    hash: &StageHash,
    start: Instant,
    usage: crate::machine::Usage,
    commit: &str,
    shard: Option<Shard>,
) -> anyhow::Result<Done> {
    let (cpu_s, peak_rss_mb) = usage.finish();
    excavo_sim::stage::write_json(&dir.join("summary.json"), &output.summary)?;
    let done = Done {
        format: RUN_FORMAT,
        stage: folder.to_string(),
        hash: hash.full.clone(),
        config_hash: hash.config.clone(),
        inputs: hash.inputs.clone(),
        shard,
        wall_s: start.elapsed().as_secs_f64(),
        cpu_s,
        peak_rss_mb,
        counts: output.counts,
        commit: commit.to_string(),
    };
    excavo_sim::stage::write_json(&dir.join("done.json"), &done)?;
    Ok(done)
}
