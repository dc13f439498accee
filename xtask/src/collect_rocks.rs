//! `cargo xtask collect --paper zhu-rocks`: the paper's dataset (Sec. VI-A) recorded in the rock
//! world. Each trajectory gets a freshly settled pile, a reference path (shallow, medium and deep
//! in turn) whose start the bucket is moved to, and one of the paper's collection policies
//! (bounded random actions, Follow, Closed-loop, Open-loop, stochastic Follow); every state is
//! recorded with its overhead image, and the open-loop lift weighs the result. Trajectories run in
//! parallel, one world per thread, and are written to one MCAP file in order as they finish.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{Context, bail};
use excavo_plan::baselines::{
    BoundedRandom, ClosedLoop, Follow, OpenLoop, PoseBounds, StochasticFollow,
};
use excavo_plan::cost::CostConfig;
use excavo_plan::mpc::{Controller, EpisodeConfig, Executed, Plant, run_episode};
use excavo_plan::path::{Depth, PathShape, dig_path};
use excavo_sim::rocks::{
    BucketState, Primitive, RocksConfig, RocksLogWriter, RocksWorld, Trajectory, TrajectoryStep,
};
use serde::{Deserialize, Serialize};

use crate::run_dir::RunDir;

/// Shares of the collection policies (normalised on use).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PolicyMix {
    pub(crate) random: f64,
    pub(crate) follow: f64,
    pub(crate) closed_loop: f64,
    pub(crate) open_loop: f64,
    pub(crate) stochastic_follow: f64,
}

impl PolicyMix {
    /// The shares in policy order (random, follow, closed-loop, open-loop, stochastic Follow).
    fn shares(&self) -> [f64; 5] {
        [self.random, self.follow, self.closed_loop, self.open_loop, self.stochastic_follow]
    }
}

/// Everything a zhu-rocks collection depends on; written resolved to `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ZhuCollectConfig {
    /// Seed of the piles and the random policies.
    pub(crate) seed: u64,
    /// How many trajectories (the paper: about 300).
    pub(crate) trajectories: usize,
    /// Worlds simulated at once.
    pub(crate) threads: usize,
    /// Most primitives per trajectory.
    pub(crate) max_actions: usize,
    /// Record the overhead image with every state.
    pub(crate) images: bool,
    /// Which policies, how often.
    pub(crate) mix: PolicyMix,
    /// Probability of Follow's choice in the stochastic Follow.
    pub(crate) p_follow: f64,
    /// Safety bounds of the random policy on the bucket pose.
    pub(crate) bounds: PoseBounds,
    /// The reference paths' shape.
    pub(crate) path: PathShape,
    /// The world.
    pub(crate) world: RocksConfig,
}

impl ZhuCollectConfig {
    /// `smoke` (3 short trajectories, for tests), `quick` (30), `full` (the paper's 300).
    pub(crate) fn profile(name: &str) -> anyhow::Result<Self> {
        let (trajectories, max_actions) = match name {
            "smoke" => (3, 5),
            "quick" => (30, 40),
            "full" => (300, 60),
            other => bail!("unknown profile `{other}` (expected smoke, quick or full)"),
        };
        Ok(Self {
            seed: 1,
            trajectories,
            threads: 2,
            max_actions,
            images: true,
            mix: PolicyMix {
                random: 0.3,
                follow: 0.15,
                closed_loop: 0.2,
                open_loop: 0.15,
                stochastic_follow: 0.2,
            },
            p_follow: 0.7,
            // Over the bin, from 3 cm above the floor to 5 cm above the rim's reach of the pile.
            bounds: PoseBounds { min: [0.40, -0.03, 0.03, -0.3], max: [0.64, 0.03, 0.16, 0.8] },
            path: PathShape::default(),
            world: RocksConfig::default(),
        })
    }

    fn validate(&self) -> anyhow::Result<()> {
        let shares = self.mix.shares();
        if shares.iter().any(|s| !(s.is_finite() && *s >= 0.0)) || shares.iter().sum::<f64>() <= 0.0
        {
            bail!("mix: shares must be finite, >= 0 and not all 0: {shares:?}");
        }
        if self.trajectories == 0 || self.threads == 0 || self.max_actions == 0 {
            bail!("trajectories, threads and max_actions must be > 0");
        }
        if !(0.0..=1.0).contains(&self.p_follow) {
            bail!("p_follow must be in [0, 1]");
        }
        self.world.validate()?;
        Ok(())
    }

    /// The policy of trajectory `i`: the shares laid out over the dataset in order.
    fn policy(&self, i: usize) -> usize {
        let shares = self.mix.shares();
        let total: f64 = shares.iter().sum();
        let u = (i as f64 + 0.5) / self.trajectories as f64 * total;
        let mut acc = 0.0;
        for (k, s) in shares.iter().enumerate() {
            acc += s;
            if u < acc {
                return k;
            }
        }
        shares.len() - 1
    }
}

const POLICY_NAMES: [&str; 5] =
    ["random", "follow", "closed-loop", "open-loop", "stochastic-follow"];

/// A rock world that records every state it reaches.
struct Recorder {
    world: RocksWorld,
    images: bool,
    steps: Vec<TrajectoryStep>,
}

impl Plant for Recorder {
    fn observe(&mut self) -> excavo_plan::Result<(BucketState, Option<Vec<f32>>)> {
        let state = self.world.state();
        if self.steps.is_empty() {
            self.steps.push(self.world.record_step(None, false, self.images));
        }
        Ok((state, None))
    }

    fn execute(&mut self, action: Primitive) -> excavo_plan::Result<Executed> {
        let e = self.world.execute(action, false)?;
        self.steps.push(self.world.record_step(Some(action), e.jammed, self.images));
        Ok(Executed { state: e.after, image: None, jammed: e.jammed })
    }

    fn finish(&mut self) -> excavo_plan::Result<f64> {
        Ok(self.world.lift_and_weigh()?.mass)
    }
}

/// One trajectory of the dataset.
fn trajectory(config: &ZhuCollectConfig, i: usize) -> anyhow::Result<(Trajectory, f64)> {
    let seed = config.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
    let mut world = RocksWorld::new(config.world, seed)?;
    let surface = world.path_surface(0.0);
    let depth = [Depth::Shallow, Depth::Medium, Depth::Deep][i % 3];
    let path = dig_path(&config.path, depth, 0.0, &surface)?;
    let approach = world.move_to(path.at(0.0), 0.05, false)?;
    let params = config.world.primitives;
    let cost = CostConfig::default();
    let episode = EpisodeConfig { max_actions: config.max_actions, ..EpisodeConfig::default() };
    let policy = config.policy(i);
    let mut controller: Box<dyn Controller> = match policy {
        0 => Box::new(BoundedRandom::new(params, config.bounds, seed)),
        1 => Box::new(Follow::new(params, cost)),
        2 => Box::new(ClosedLoop::new(params, cost)),
        3 => Box::new(OpenLoop::plan(&world.state(), &path, params, cost, &episode)),
        _ => Box::new(StochasticFollow::new(params, cost, config.p_follow, seed)),
    };
    let mut recorder = Recorder { world, images: config.images, steps: Vec::new() };
    let (jammed, mass) = if approach.jammed {
        // The pile reached above the path's start: a trajectory of its first state only.
        recorder.observe()?;
        (true, 0.0)
    } else {
        let ep = run_episode(&mut recorder, controller.as_mut(), &path, &episode)?;
        (ep.jammed, ep.mass)
    };
    let sim_time = recorder.world.time();
    let t = Trajectory {
        id: i as u32,
        seed,
        policy: POLICY_NAMES[policy].to_string(),
        steps: recorder.steps,
        jammed,
        mass,
    };
    Ok((t, sim_time))
}

/// Per-policy counts in the report.
#[derive(Debug, Default, Serialize)]
pub(crate) struct PolicyStats {
    pub(crate) trajectories: usize,
    pub(crate) jammed: usize,
    pub(crate) primitives: usize,
    pub(crate) mean_mass_g: f64,
}

/// What a collection produced, written to `data/summary.json`.
#[derive(Debug, Serialize)]
pub(crate) struct ZhuCollectReport {
    pub(crate) run_dir: PathBuf,
    pub(crate) log: PathBuf,
    pub(crate) trajectories: usize,
    pub(crate) trajectories_read_back: usize,
    pub(crate) states: usize,
    pub(crate) policies: BTreeMap<String, PolicyStats>,
    pub(crate) simulated_s: f64,
    pub(crate) wall_s: f64,
    /// Simulated seconds per wall-clock second, all threads together.
    pub(crate) real_time_factor: f64,
    pub(crate) threads: usize,
}

/// Runs the zhu-rocks collection into a new run folder under `runs`.
pub(crate) fn zhu_rocks(
    runs: &Path,
    profile: &str,
    config: ZhuCollectConfig,
) -> anyhow::Result<ZhuCollectReport> {
    config.validate()?;
    let run = RunDir::create(runs, "zhu-rocks", profile)?;
    run.write_atomic("config.toml", &toml::to_string(&config).context("serialising the config")?)?;
    let log_path = run.data("rocks.mcap");
    let mut writer = RocksLogWriter::create(&log_path, &config.world)?;
    let n = config.trajectories;
    let bar = crate::progress_bar(n as u64, "{msg} {bar:40} {pos}/{len} trajectories ({eta})")
        .with_message("zhu-rocks: collecting");
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let mut policies: BTreeMap<String, PolicyStats> = BTreeMap::new();
    let (mut states, mut simulated_s) = (0, 0.0);
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let (tx, rx) = mpsc::channel();
        for _ in 0..config.threads.min(n) {
            let (tx, next, config) = (tx.clone(), &next, &config);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let result = trajectory(config, i).with_context(|| format!("trajectory {i}"));
                    let failed = result.is_err();
                    if tx.send((i, result)).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Write in order as soon as the next trajectory is in.
        let mut pending = BTreeMap::new();
        let mut written = 0;
        for (i, result) in rx {
            let result = result.inspect_err(|_| next.store(n, Ordering::Relaxed))?;
            pending.insert(i, result);
            while let Some((t, sim)) = pending.remove(&written) {
                writer.write_trajectory(&t)?;
                let stats = policies.entry(t.policy.clone()).or_default();
                stats.trajectories += 1;
                stats.jammed += usize::from(t.jammed);
                stats.primitives += t.steps.len() - 1;
                stats.mean_mass_g += 1000.0 * t.mass;
                states += t.steps.len();
                simulated_s += sim;
                written += 1;
                bar.inc(1);
            }
        }
        if written != n {
            bail!("only {written} of {n} trajectories finished");
        }
        Ok(())
    })?;
    writer.finish()?;
    bar.finish_and_clear();
    let wall_s = start.elapsed().as_secs_f64();
    for stats in policies.values_mut() {
        stats.mean_mass_g /= stats.trajectories as f64;
    }
    let log = excavo_sim::rocks::read_log_file(&log_path)?;
    if let Some(damage) = log.damage {
        return Err(damage).context("reading the dataset back");
    }
    let report = ZhuCollectReport {
        run_dir: run.root.clone(),
        log: log_path,
        trajectories: n,
        trajectories_read_back: log.trajectories.len(),
        states,
        policies,
        simulated_s,
        wall_s,
        real_time_factor: simulated_s / wall_s,
        threads: config.threads,
    };
    if report.trajectories_read_back != n {
        bail!("read back {} trajectories, wrote {n}", report.trajectories_read_back);
    }
    run.write_atomic("data/summary.json", &serde_json::to_string_pretty(&report)?)?;
    tracing::info!(trajectories = n, seconds = wall_s, "zhu-rocks collection done");
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_collection_writes_a_readable_dataset() {
        let runs = std::env::temp_dir().join(format!("excavo-xtask-rocks-{}", std::process::id()));
        let config = ZhuCollectConfig::profile("smoke").unwrap();
        let report = zhu_rocks(&runs, "smoke", config.clone()).unwrap();
        assert_eq!(report.trajectories_read_back, 3);
        let log = excavo_sim::rocks::read_log_file(&report.log).unwrap();
        for (i, t) in log.trajectories.iter().enumerate() {
            assert_eq!(t.id as usize, i);
            assert!(t.steps.len() >= 2 && t.steps.len() <= config.max_actions + 1);
            assert!(t.steps.iter().all(|s| s.image.is_some()));
            assert!(t.steps[0].action.is_none() && t.steps[1].action.is_some());
        }
        let names: Vec<&str> = log.trajectories.iter().map(|t| t.policy.as_str()).collect();
        assert_eq!(names, ["random", "closed-loop", "stochastic-follow"]);
        let resolved: ZhuCollectConfig =
            toml::from_str(&std::fs::read_to_string(report.run_dir.join("config.toml")).unwrap())
                .unwrap();
        assert_eq!(resolved, config);
        std::fs::remove_dir_all(&runs).unwrap();
    }

    #[test]
    fn the_full_profile_lays_out_the_papers_policies() {
        let config = ZhuCollectConfig::profile("full").unwrap();
        let mut counts = [0; 5];
        for i in 0..config.trajectories {
            counts[config.policy(i)] += 1;
        }
        assert_eq!(counts, [90, 45, 60, 45, 60]);
        let mut bad = config.clone();
        bad.mix.follow = f64::NAN;
        assert!(bad.validate().is_err());
    }
}
