//! zhu-rocks' data-collection stage (Sec. VI-A): trajectories recorded in the rock world, each
//! with a freshly settled pile, a reference path (shallow, medium and deep in turn) whose start
//! the bucket is moved to, and one of the paper's collection policies (bounded random actions,
//! Follow, Closed-loop, Open-loop, stochastic Follow). Every state is recorded with its overhead
//! image, and the open-loop lift weighs the result.
//!
//! A trajectory depends only on the config and its index, so the work shards by index
//! ([`Shard`]): [`collect`] records a shard's trajectories (several worlds at once, written to
//! one MCAP in index order as they finish) and [`merge`] joins the shards' logs into the log an
//! unsharded run writes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

use excavo_sim::rocks::{
    Capture, RocksConfig, RocksLogWriter, RocksWorld, Stream, Trajectory, read_log_file,
};
use excavo_sim::stage::{Progress, Shard};
use serde::{Deserialize, Serialize};

use crate::baselines::{BoundedRandom, ClosedLoop, Follow, OpenLoop, PoseBounds, StochasticFollow};
use crate::cost::CostConfig;
use crate::mpc::{Controller, EpisodeConfig, Plant, run_episode};
use crate::path::{Depth, DrawnPath, PathFamily, PathShape};
use crate::rocks_plant::RocksPlant;
use crate::{Error, Result};

/// The paper's collection policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CollectionPolicy {
    /// Uniformly random primitives inside safety bounds on the pose.
    Random,
    /// The Follow baseline.
    Follow,
    /// The Closed-loop baseline (Follow with wiggles).
    ClosedLoop,
    /// The Open-loop baseline (the Closed-loop plan made ahead, replayed blind).
    OpenLoop,
    /// Follow's choice with probability `p_follow`, otherwise random.
    StochasticFollow,
}

impl CollectionPolicy {
    /// All five, in the order of [`PolicyMix`].
    pub const ALL: [CollectionPolicy; 5] =
        [Self::Random, Self::Follow, Self::ClosedLoop, Self::OpenLoop, Self::StochasticFollow];

    /// The name in logs and reports (`random`, `follow`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Follow => "follow",
            Self::ClosedLoop => "closed-loop",
            Self::OpenLoop => "open-loop",
            Self::StochasticFollow => "stochastic-follow",
        }
    }
}

/// Shares of the collection policies (normalised on use).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMix {
    /// Bounded random actions.
    pub random: f64,
    /// Follow.
    pub follow: f64,
    /// Closed-loop.
    pub closed_loop: f64,
    /// Open-loop.
    pub open_loop: f64,
    /// Stochastic Follow.
    pub stochastic_follow: f64,
}

impl PolicyMix {
    /// The shares in [`CollectionPolicy::ALL`]'s order.
    pub fn shares(&self) -> [f64; 5] {
        [self.random, self.follow, self.closed_loop, self.open_loop, self.stochastic_follow]
    }
}

/// Mixed into a trajectory's seed for its path draw.
const PATH_STREAM: u64 = 0x7061_7468_7061_7468;

/// Most primitives a trajectory may take.
pub const MAX_ACTIONS: usize = 1000;

/// Most trajectories a collection may ask for: ten times the paper's.
pub const MAX_TRAJECTORIES: usize = 3000;

/// Everything a zhu-rocks collection depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectionConfig {
    /// Seed of the piles and the random policies.
    pub seed: u64,
    /// How many trajectories (the paper: about 300).
    pub trajectories: usize,
    /// Worlds simulated at once.
    pub threads: usize,
    /// Most primitives per trajectory.
    pub max_actions: usize,
    /// Record the overhead image with every state.
    pub images: bool,
    /// Which policies, how often.
    pub mix: PolicyMix,
    /// Probability of Follow's choice in the stochastic Follow.
    pub p_follow: f64,
    /// Safety bounds of the random policy on the bucket pose.
    pub bounds: PoseBounds,
    /// The reference paths' shape (every field the family does not draw).
    #[serde(default)]
    pub path: PathShape,
    /// Where the paths are drawn from, so that none is one of the evaluation's three on
    /// `path` (absent: the three evaluation paths in turn, as before; left out when absent,
    /// so that older runs' stage hashes stay theirs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<PathFamily>,
    /// The world (the default rock world unless given).
    #[serde(default)]
    pub world: RocksConfig,
}

impl CollectionConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |field: &str, reason: String| Err(Error::InvalidConfig { field: field.into(), reason });
        let shares = self.mix.shares();
        if shares.iter().any(|s| !(s.is_finite() && *s >= 0.0)) || shares.iter().sum::<f64>() <= 0.0
        {
            return bad("mix", format!("shares must be finite, >= 0 and not all 0: {shares:?}"));
        }
        for (field, v, max) in [
            ("trajectories", self.trajectories, MAX_TRAJECTORIES),
            ("threads", self.threads, 256),
            ("max_actions", self.max_actions, MAX_ACTIONS),
        ] {
            if v == 0 || v > max {
                return bad(field, format!("must be 1..={max}, got {v}"));
            }
        }
        self.bounds.validate()?;
        if !(0.0..=1.0).contains(&self.p_follow) {
            return bad("p_follow", format!("must be in [0, 1], got {}", self.p_follow));
        }
        self.world.validate()?;
        self.path.validate(&self.world.bin)?;
        if let Some(family) = &self.family {
            family.validate(&self.path, &self.world.bin)?;
        }
        // The world checks its home pose by inverse kinematics when it is built, inside the
        // stage; checked here too, so that an unreachable home is refused before a run starts.
        self.world.check_reachable(&excavo_sim::rocks::franka::Arm::panda_bucket())?;
        Ok(())
    }

    /// The policy of trajectory `i`: the shares laid out over the dataset in order.
    pub fn policy(&self, i: usize) -> CollectionPolicy {
        let shares = self.mix.shares();
        let total: f64 = shares.iter().sum();
        let u = (i as f64 + 0.5) / self.trajectories as f64 * total;
        let mut acc = 0.0;
        for (k, s) in shares.iter().enumerate() {
            acc += s;
            if u < acc {
                return CollectionPolicy::ALL[k];
            }
        }
        CollectionPolicy::StochasticFollow
    }

    /// The path depth class of trajectory `i`: shallow, medium and deep in turn, or the
    /// nearest to its drawn depth when paths come from a family.
    pub fn depth(&self, i: usize) -> Depth {
        self.drawn_path(i).depth_class()
    }

    /// The path shape and depth trajectory `i` tracks: the evaluation's three in turn, or a
    /// draw from the family (from the trajectory's seed) that is none of them.
    pub fn drawn_path(&self, i: usize) -> DrawnPath {
        let depth = [Depth::Shallow, Depth::Medium, Depth::Deep][i % 3];
        match &self.family {
            None => DrawnPath::evaluation(self.path, depth),
            Some(family) => {
                let evaluation = Depth::ALL.map(|d| DrawnPath::evaluation(self.path, d));
                // A stream of its own: the pile's draws stay those of the seed.
                let mut rng = excavo_sim::rng_from_seed(self.trajectory_seed(i) ^ PATH_STREAM);
                family.draw(&self.path, &evaluation, &mut rng)
            }
        }
    }

    /// The pile and policy seed of trajectory `i`.
    pub fn trajectory_seed(&self, i: usize) -> u64 {
        self.seed.wrapping_mul(1_000_003).wrapping_add(i as u64)
    }
}

/// One trajectory of a collection, as the summary lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryRecord {
    /// Index in the dataset.
    pub id: u32,
    /// Seed of its pile and policy.
    pub seed: u64,
    /// The policy that chose its actions.
    pub policy: CollectionPolicy,
    /// Its reference path's depth class.
    pub depth: Depth,
    /// Its reference path's drag depth (m; absent in summaries written before paths were
    /// drawn from a family).
    #[serde(default)]
    pub depth_m: Option<f64>,
    /// Recorded states (the first and one per primitive).
    pub states: usize,
    /// Whether it ended in a jam.
    pub jammed: bool,
    /// Excavated mass after the lift (kg; 0 if jammed).
    pub mass_kg: f64,
    /// Simulated time (s).
    pub simulated_s: f64,
}

/// What a collection (or a shard of one) recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectionSummary {
    /// Which trajectories this covers.
    pub shard: Shard,
    /// Its trajectories in index order, as read back from the log.
    pub trajectories: Vec<TrajectoryRecord>,
}

impl CollectionSummary {
    /// Recorded states in all.
    pub fn states(&self) -> usize {
        self.trajectories.iter().map(|t| t.states).sum()
    }

    /// Simulated time in all (s).
    pub fn simulated_s(&self) -> f64 {
        self.trajectories.iter().map(|t| t.simulated_s).sum()
    }
}

/// Records trajectory `i` of the dataset; returns it and its simulated time (s).
pub fn record_trajectory(config: &CollectionConfig, i: usize) -> Result<(Trajectory, f64)> {
    let seed = config.trajectory_seed(i);
    let mut world = RocksWorld::new(config.world, seed)?;
    let surface = world.path_surface(0.0);
    let path = config.drawn_path(i).path(0.0, &surface)?;
    let approach = world.move_to(path.at(0.0), 0.05, Stream::Discard)?;
    let params = config.world.primitives;
    let cost = CostConfig::default();
    let episode = EpisodeConfig { max_actions: config.max_actions, ..EpisodeConfig::default() };
    let policy = config.policy(i);
    let mut controller: Box<dyn Controller> = match policy {
        CollectionPolicy::Random => Box::new(BoundedRandom::new(params, config.bounds, seed)?),
        CollectionPolicy::Follow => Box::new(Follow::new(params, cost)),
        CollectionPolicy::ClosedLoop => Box::new(ClosedLoop::new(params, cost)),
        CollectionPolicy::OpenLoop => {
            Box::new(OpenLoop::plan(&world.state(), &path, params, cost, &episode))
        }
        CollectionPolicy::StochasticFollow => {
            Box::new(StochasticFollow::new(params, cost, config.p_follow, seed))
        }
    };
    let capture = if config.images { Capture::WithImage } else { Capture::StateOnly };
    let mut plant = RocksPlant::new(world, None).recording(capture);
    let (jammed, mass) = if approach.jammed {
        // The pile reached above the path's start: a trajectory of its first state only.
        plant.observe()?;
        (true, 0.0)
    } else {
        let ep = run_episode(&mut plant, controller.as_mut(), &path, &episode)?;
        (ep.jammed, ep.mass)
    };
    let steps = plant.take_recording();
    let trajectory =
        Trajectory { id: i as u32, seed, policy: policy.name().to_string(), steps, jammed, mass };
    Ok((trajectory, plant.world.time()))
}

/// Records `shard`'s trajectories of `config` into the MCAP log at `log_path` (atomically), on
/// `config.threads` worlds at once, reads the log back and summarises it. `progress` counts
/// trajectories.
pub fn collect(
    config: &CollectionConfig,
    shard: Shard,
    log_path: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<CollectionSummary> {
    config.validate()?;
    let ids: Vec<usize> = (0..config.trajectories).filter(|&i| shard.owns(i)).collect();
    let n = ids.len();
    let mut writer = RocksLogWriter::create(log_path, &config.world)?;
    let mut simulated = BTreeMap::new();
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::channel();
        for _ in 0..config.threads.min(n) {
            let (tx, next, ids) = (tx.clone(), &next, &ids);
            scope.spawn(move || {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = ids.get(k) else { break };
                    let result = record_trajectory(config, i);
                    let failed = result.is_err();
                    if tx.send((k, result)).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Write in order as soon as the next trajectory is in.
        let mut pending = BTreeMap::new();
        let mut written = 0;
        for (k, result) in rx {
            let result = result.inspect_err(|_| next.store(n, Ordering::Relaxed))?;
            pending.insert(k, result);
            while let Some((t, sim)) = pending.remove(&written) {
                writer.write_trajectory(&t)?;
                simulated.insert(t.id, sim);
                written += 1;
                progress(Progress::new(written as u64, n as u64, "trajectories"));
            }
        }
        if written != n {
            return Err(Error::Plant(format!("only {written} of {n} trajectories finished")));
        }
        Ok(())
    })?;
    writer.finish()?;
    summarise(config, shard, &[log_path.to_path_buf()], &simulated)
}

/// Reads the logs back and lists their trajectories, checking that they are exactly `shard`'s.
fn summarise(
    config: &CollectionConfig,
    shard: Shard,
    logs: &[PathBuf],
    simulated: &BTreeMap<u32, f64>,
) -> Result<CollectionSummary> {
    let mut trajectories = Vec::new();
    for path in logs {
        let log = read_log_file(path)?.whole()?;
        for t in log.trajectories {
            let i = t.id as usize;
            trajectories.push(TrajectoryRecord {
                id: t.id,
                seed: t.seed,
                policy: config.policy(i),
                depth: config.depth(i),
                depth_m: Some(config.drawn_path(i).depth),
                states: t.steps.len(),
                jammed: t.jammed,
                mass_kg: t.mass,
                simulated_s: simulated.get(&t.id).copied().unwrap_or(f64::NAN),
            });
        }
    }
    trajectories.sort_by_key(|t| t.id);
    let expected: Vec<u32> =
        (0..config.trajectories).filter(|&i| shard.owns(i)).map(|i| i as u32).collect();
    let found: Vec<u32> = trajectories.iter().map(|t| t.id).collect();
    if found != expected {
        return Err(Error::Plant(format!(
            "the logs hold trajectories {found:?}, shard {shard} of {} needs {expected:?}",
            config.trajectories
        )));
    }
    Ok(CollectionSummary { shard, trajectories })
}

/// Joins the logs and summaries of shards `0/N .. N-1/N` of one collection into the log at
/// `log_path` (trajectories in index order, byte for byte what an unsharded run writes) and the
/// unsharded summary.
pub fn merge(
    config: &CollectionConfig,
    shards: &[(CollectionSummary, PathBuf)],
    log_path: &Path,
) -> Result<CollectionSummary> {
    config.validate()?;
    let count = shards.len() as u32;
    let mut by_index: BTreeMap<u32, &(CollectionSummary, PathBuf)> = BTreeMap::new();
    for s in shards {
        if s.0.shard.count() != count || by_index.insert(s.0.shard.index(), s).is_some() {
            return Err(Error::InvalidConfig {
                field: "shards".into(),
                reason: format!("need shards 0/{count} .. {}/{count}, each once", count - 1),
            });
        }
    }
    let mut logs = Vec::new();
    for (summary, path) in by_index.values() {
        let log = read_log_file(path)?.whole()?;
        let ids: Vec<u32> = log.trajectories.iter().map(|t| t.id).collect();
        let listed: Vec<u32> = summary.trajectories.iter().map(|t| t.id).collect();
        if ids != listed {
            return Err(Error::Plant(format!(
                "shard {}: its log holds {ids:?}, its summary lists {listed:?}",
                summary.shard
            )));
        }
        logs.push(log.trajectories.into_iter().peekable());
    }
    let mut writer = RocksLogWriter::create(log_path, &config.world)?;
    let mut simulated = BTreeMap::new();
    for (summary, _) in by_index.values() {
        simulated.extend(summary.trajectories.iter().map(|t| (t.id, t.simulated_s)));
    }
    // Round-robin by index: trajectory i is the next one of shard i % count.
    for i in 0..config.trajectories {
        let log = &mut logs[i % count as usize];
        match log.next() {
            Some(t) if t.id as usize == i => writer.write_trajectory(&t)?,
            other => {
                return Err(Error::Plant(format!(
                    "trajectory {i} is missing from its shard's log (found {:?})",
                    other.map(|t| t.id)
                )));
            }
        }
    }
    writer.finish()?;
    summarise(config, Shard::WHOLE, &[log_path.to_path_buf()], &simulated)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(trajectories: usize) -> CollectionConfig {
        CollectionConfig {
            seed: 1,
            trajectories,
            threads: 2,
            max_actions: 3,
            images: false,
            mix: PolicyMix {
                random: 0.3,
                follow: 0.15,
                closed_loop: 0.2,
                open_loop: 0.15,
                stochastic_follow: 0.2,
            },
            p_follow: 0.7,
            bounds: PoseBounds { min: [0.40, -0.03, 0.03, -0.3], max: [0.64, 0.03, 0.19, 0.8] },
            path: PathShape::default(),
            family: None,
            world: RocksConfig::default(),
        }
    }

    /// The family of the quick and full profiles.
    fn family() -> PathFamily {
        PathFamily {
            depth: [0.02, 0.11],
            start_x: [0.59, 0.65],
            dig_length: [0.04, 0.07],
            drag_length: [0.06, 0.10],
            dig_pitch: [-0.1, 0.1],
        }
    }

    #[test]
    fn no_collected_path_is_an_evaluation_path() {
        let c = CollectionConfig { family: Some(family()), ..config(3000) };
        c.validate().unwrap();
        let evaluation = Depth::ALL.map(|d| DrawnPath::evaluation(c.path, d));
        let mut classes = [0; 3];
        for i in 0..c.trajectories {
            let drawn = c.drawn_path(i);
            assert!(
                !evaluation.iter().any(|e| drawn.same_as(e, PathFamily::SAME)),
                "trajectory {i} tracks an evaluation path: {drawn:?}"
            );
            assert_eq!(drawn, c.drawn_path(i), "drawn from the trajectory's seed");
            classes[Depth::ALL.iter().position(|d| *d == c.depth(i)).unwrap()] += 1;
            assert!((0.02..=0.11).contains(&drawn.depth));
        }
        assert!(classes.iter().all(|n| *n > 500), "every depth class occurs: {classes:?}");
        // A family that spans an evaluation path in every field draws beside it, never on it.
        let narrow = PathFamily {
            depth: [0.055, 0.07],
            start_x: [c.path.start_x; 2],
            dig_length: [c.path.dig_length; 2],
            drag_length: [c.path.drag_length; 2],
            dig_pitch: [c.path.dig_pitch; 2],
        };
        let mut rng = excavo_sim::rng_from_seed(3);
        for _ in 0..100 {
            let d = narrow.draw(&c.path, &evaluation, &mut rng);
            assert!((d.depth - 0.06).abs() > PathFamily::SAME[0], "{d:?}");
        }
        // Without a family: the three evaluation paths in turn.
        let plain = config(3);
        assert_eq!(plain.drawn_path(4), DrawnPath::evaluation(plain.path, Depth::Medium));
        let bad = PathFamily { depth: [0.05, 0.01], ..family() };
        assert!(CollectionConfig { family: Some(bad), ..config(3) }.validate().is_err());
        let far = PathFamily { start_x: [0.59, 0.95], ..family() };
        assert!(CollectionConfig { family: Some(far), ..config(3) }.validate().is_err());
    }

    #[test]
    fn the_policies_are_laid_out_by_their_shares() {
        let c = config(300);
        let mut counts = [0; 5];
        for i in 0..c.trajectories {
            counts[CollectionPolicy::ALL.iter().position(|p| *p == c.policy(i)).unwrap()] += 1;
        }
        assert_eq!(counts, [90, 45, 60, 45, 60]);
        let mut bad = c.clone();
        bad.mix.follow = f64::NAN;
        assert!(bad.validate().is_err());
    }

    #[test]
    fn two_shards_merge_into_the_unsharded_collection() {
        let dir = std::env::temp_dir().join(format!("excavo-collection-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let c = config(3);
        let whole = collect(&c, Shard::WHOLE, &dir.join("whole.mcap"), &mut |_| {}).unwrap();
        assert_eq!(whole.trajectories.len(), 3);
        let mut shards = Vec::new();
        for index in 0..2 {
            let path = dir.join(format!("shard{index}.mcap"));
            let summary = collect(&c, Shard::new(index, 2).unwrap(), &path, &mut |_| {}).unwrap();
            shards.push((summary, path));
        }
        assert_eq!(shards[0].0.trajectories.len(), 2);
        let merged = merge(&c, &shards, &dir.join("merged.mcap")).unwrap();
        let whole_bytes = std::fs::read(dir.join("whole.mcap")).unwrap();
        let merged_bytes = std::fs::read(dir.join("merged.mcap")).unwrap();
        let missing = merge(&c, &shards[..1], &dir.join("bad.mcap"));
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(merged, whole);
        assert!(merged_bytes == whole_bytes, "the merged log is the unsharded one byte for byte");
        assert!(missing.is_err());
    }
}
