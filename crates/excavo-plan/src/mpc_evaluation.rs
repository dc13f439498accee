//! zhu-rocks' MPC evaluation (Sec. VI-C, Table II): every method — the three baselines and the
//! planners over a dynamics model — tracks the shallow, medium and deep evaluation paths on fresh
//! piles, a trial per (method, path, trial number). Trial `t` on a path digs the same pile for
//! every method (a paired comparison), drawn from seeds that no collection or pretraining pile
//! uses ([`check_disjoint_seeds`]). Each trial runs until the path is done, the arm jams, or the
//! primitive limit, then lifts and weighs; it is logged to its own MCAP file (states, forces,
//! images, actions and, for a planner, every decision's predicted sequence and objective) and
//! summarised in a [`TrialRecord`]. A trial that fails in the world (IK, physics) is a record
//! with its reason, never dropped. Trials shard by index ([`Shard`]); [`merge`] joins shards.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use excavo_sim::rocks::{
    CameraInput, Capture, Primitive, RocksConfig, RocksLogWriter, RocksWorld, Stream, Trajectory,
};
use excavo_sim::stage::{Progress, Shard};
use serde::{Deserialize, Serialize};

use crate::baselines::{ClosedLoop, Follow, OpenLoop};
use crate::cost::CostConfig;
use crate::kinematic::KinematicModel;
use crate::model::{DynamicsModel, History};
use crate::mpc::{Controller, Episode, EpisodeConfig, MpcController, run_episode};
use crate::oracle::{OracleModel, OraclePlant, SnapshotSlot};
use crate::path::{Depth, PathShape, ReferencePath, Waypoint, dig_path};
use crate::planner::{Plan, PlannerConfig};
use crate::rocks_plant::RocksPlant;
use crate::{Error, Result};

/// Which model a planner searches over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanningModel {
    /// The learned multimodal model (the paper's).
    #[default]
    Learned,
    /// Dead reckoning: nominal displacements, the last force held (ours: what the learned
    /// dynamics add).
    Kinematics,
    /// The true world, restored to the plant's state for every sequence (ours: an upper bound
    /// that separates model error from planner error; slow, for small budgets).
    Oracle,
}

/// One row of Table II: a baseline, or a planner over a model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "controller", rename_all = "snake_case", deny_unknown_fields)]
pub enum MethodConfig {
    /// Follow: the primitive that moves closest to the path.
    Follow,
    /// Follow with a wiggle every two actions.
    ClosedLoop,
    /// The Closed-loop plan made ahead and replayed blind.
    OpenLoop,
    /// MPC: `planner` over `model`, replanning every primitive.
    Mpc {
        /// The search.
        planner: PlannerConfig,
        /// The model (absent: the learned one).
        #[serde(default)]
        model: PlanningModel,
    },
}

impl MethodConfig {
    /// Its name in logs and reports (`follow`, `brute-force k=3`, `mcts k=5 1000x20 /
    /// kinematics`, ...).
    pub fn name(&self) -> String {
        match self {
            Self::Follow => "follow".into(),
            Self::ClosedLoop => "closed-loop".into(),
            Self::OpenLoop => "open-loop".into(),
            Self::Mpc { planner, model } => {
                let base = match planner {
                    PlannerConfig::BruteForce { horizon } => format!("brute-force k={horizon}"),
                    PlannerConfig::RandomShooting { horizon, budget } => {
                        format!("rs k={horizon} n={budget}")
                    }
                    PlannerConfig::Mcts { horizon, expansions, rollouts, selection } => {
                        let mut n = format!("mcts k={horizon} {expansions}x{rollouts}");
                        if *selection == crate::Selection::BestRollout {
                            n.push_str(" best-rollout");
                        }
                        n
                    }
                };
                match model {
                    PlanningModel::Learned => base,
                    PlanningModel::Kinematics => format!("{base} / kinematics"),
                    PlanningModel::Oracle => format!("{base} / oracle"),
                }
            }
        }
    }

    /// Whether it plans over the learned model.
    pub fn uses_learned_model(&self) -> bool {
        matches!(self, Self::Mpc { model: PlanningModel::Learned, .. })
    }
}

/// Everything the evaluation depends on besides the world and the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// Seed of the evaluation piles and the planners' draws.
    pub seed: u64,
    /// Trials per method and path (the paper: 10).
    pub trials: usize,
    /// Trials run at once.
    pub threads: usize,
    /// When a trial stops.
    pub episode: EpisodeConfig,
    /// Record the camera images in the trials' logs.
    pub images: bool,
    /// The evaluation paths' shape (the collection's `path`).
    #[serde(default)]
    pub path: PathShape,
    /// The rows of Table II, in order.
    pub methods: Vec<MethodConfig>,
    /// The planners' objective (eq. 2) and the baselines' distance: the paper's unless given
    /// (left out of a written config when it is the paper's, so older runs keep their hashes).
    #[serde(default, skip_serializing_if = "CostConfig::is_paper")]
    pub cost: CostConfig,
}

impl MethodConfig {
    /// Table II's nine rows, in the paper's order: the three baselines, brute force at k = 3
    /// and 5, random shooting and MCTS at k = 5 and 7 with the budget of 20,000 sequences.
    pub fn table2() -> Vec<MethodConfig> {
        let mpc = |planner| Self::Mpc { planner, model: PlanningModel::Learned };
        let mcts = |horizon| PlannerConfig::Mcts {
            horizon,
            expansions: 1000,
            rollouts: 20,
            selection: crate::Selection::AverageValue,
        };
        vec![
            Self::Follow,
            Self::ClosedLoop,
            Self::OpenLoop,
            mpc(PlannerConfig::BruteForce { horizon: 3 }),
            mpc(PlannerConfig::BruteForce { horizon: 5 }),
            mpc(PlannerConfig::RandomShooting { horizon: 5, budget: 20_000 }),
            mpc(PlannerConfig::RandomShooting { horizon: 7, budget: 20_000 }),
            mpc(mcts(5)),
            mpc(mcts(7)),
        ]
    }

    /// The key of its Table II row in the paper's numbers (`follow`, `brute_force_k5`, `rs_k7`,
    /// `mcts_k5`, ...), for the paper's settings only: `None` for ours (another budget, MCTS by
    /// best rollout, the kinematic model).
    pub fn paper_key(&self) -> Option<String> {
        match self {
            Self::Follow => Some("follow".into()),
            Self::ClosedLoop => Some("closed_loop".into()),
            Self::OpenLoop => Some("open_loop".into()),
            Self::Mpc { model: PlanningModel::Kinematics | PlanningModel::Oracle, .. } => None,
            Self::Mpc { planner, .. } => match *planner {
                PlannerConfig::BruteForce { horizon } => Some(format!("brute_force_k{horizon}")),
                PlannerConfig::RandomShooting { horizon, budget: 20_000 } => {
                    Some(format!("rs_k{horizon}"))
                }
                PlannerConfig::Mcts {
                    horizon,
                    expansions,
                    rollouts,
                    selection: crate::Selection::AverageValue,
                } if expansions * rollouts == 20_000 => Some(format!("mcts_k{horizon}")),
                _ => None,
            },
        }
    }
}

impl Default for EvaluationConfig {
    /// Table II as the paper ran it: the nine methods, 10 trials per path, 60 primitives at
    /// most, on piles of seed 202 (none of the profiles' collection or pretraining piles).
    fn default() -> Self {
        Self {
            seed: 202,
            trials: 10,
            threads: 2,
            episode: EpisodeConfig::default(),
            images: true,
            path: PathShape::default(),
            methods: MethodConfig::table2(),
            cost: CostConfig::default(),
        }
    }
}

/// Mixed into the evaluation's pile seeds.
const EVALUATION_STREAM: u64 = 0x6576_616c_0000_0000;

/// Most trials per method and path: ten times the full profile's.
pub const MAX_TRIALS: usize = 1000;

/// Which trial an index is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrialUnit {
    /// Index into the methods.
    pub method: usize,
    /// The path.
    pub depth: Depth,
    /// The trial number on that path.
    pub trial: usize,
}

impl EvaluationConfig {
    /// Checks the sizes, the planners and the path against `world`'s bin.
    pub fn validate(&self, world: &RocksConfig) -> Result<()> {
        let bad =
            |field: &str, reason: String| Err(Error::InvalidConfig { field: field.into(), reason });
        if self.trials == 0 || self.trials > MAX_TRIALS {
            return bad("trials", format!("must be 1..={MAX_TRIALS}, got {}", self.trials));
        }
        if self.threads == 0 || self.threads > 256 {
            return bad("threads", format!("must be 1..=256, got {}", self.threads));
        }
        if self.episode.max_actions == 0
            || self.episode.max_actions > crate::collection::MAX_ACTIONS
        {
            return bad(
                "episode.max_actions",
                format!(
                    "must be 1..={}, got {}",
                    crate::collection::MAX_ACTIONS,
                    self.episode.max_actions
                ),
            );
        }
        if !(self.episode.end_progress > 0.0 && self.episode.end_progress <= 1.0) {
            return bad(
                "episode.end_progress",
                format!("must be in (0, 1], got {}", self.episode.end_progress),
            );
        }
        self.cost.validate()?;
        if self.methods.is_empty() {
            return bad("methods", "at least one is needed".into());
        }
        let mut names = BTreeSet::new();
        for (i, m) in self.methods.iter().enumerate() {
            if let MethodConfig::Mpc { planner, .. } = m {
                planner.validate().map_err(|e| Error::InvalidConfig {
                    field: format!("methods[{i}]"),
                    reason: e.to_string(),
                })?;
            }
            if !names.insert(m.name()) {
                return bad(&format!("methods[{i}]"), format!("`{}` is listed twice", m.name()));
            }
        }
        self.path.validate(&world.bin)
    }

    /// How many trials: methods x paths x trials.
    pub fn unit_count(&self) -> usize {
        self.methods.len() * Depth::ALL.len() * self.trials
    }

    /// Trial `index` of the order methods, then paths (shallow first), then trial numbers;
    /// `None` past [`Self::unit_count`].
    pub fn unit(&self, index: usize) -> Option<TrialUnit> {
        if index >= self.unit_count() {
            return None;
        }
        let per_method = Depth::ALL.len() * self.trials;
        Some(TrialUnit {
            method: index / per_method,
            depth: Depth::ALL[index % per_method / self.trials],
            trial: index % self.trials,
        })
    }

    /// Every trial in order: methods, then paths (shallow first), then trial numbers.
    pub fn units(&self) -> Vec<TrialUnit> {
        (0..self.unit_count()).filter_map(|i| self.unit(i)).collect()
    }

    /// The pile seed of trial `trial` on the `depth` path (the same for every method), on a
    /// stream of its own: a collection or pretraining of the same seed (`--seed`) draws other
    /// piles.
    pub fn pile_seed(&self, depth: Depth, trial: usize) -> u64 {
        let d = Depth::ALL.iter().position(|x| *x == depth).unwrap_or(0) as u64;
        self.seed.wrapping_mul(1_000_003).wrapping_add(d * MAX_TRIALS as u64 + trial as u64)
            ^ EVALUATION_STREAM
    }

    /// Every pile seed the evaluation uses.
    pub fn pile_seeds(&self) -> BTreeSet<u64> {
        Depth::ALL.iter().flat_map(|d| (0..self.trials).map(|t| self.pile_seed(*d, t))).collect()
    }
}

/// Refuses an evaluation whose piles are any of `others`' (named sets of pile seeds, e.g. the
/// collection's and the pretraining's): Table II is measured on piles the model never saw.
pub fn check_disjoint_seeds(
    config: &EvaluationConfig,
    others: &[(&str, BTreeSet<u64>)],
) -> Result<()> {
    let ours = config.pile_seeds();
    for (name, seeds) in others {
        if let Some(s) = ours.intersection(seeds).next() {
            return Err(Error::InvalidConfig {
                field: "seed".into(),
                reason: format!("pile seed {s} is also one of the {name}'s piles"),
            });
        }
    }
    Ok(())
}

/// The model the planners search over, built once per worker thread (planners keep caches).
pub type ModelFactory<'a> = &'a (dyn Fn() -> Result<Box<dyn DynamicsModel + Send>> + Sync);

/// The learned model with what it reads from the camera.
#[derive(Clone, Copy)]
pub struct LearnedModel<'a> {
    /// Builds one.
    pub build: ModelFactory<'a>,
    /// Its camera input (`None`: no vision).
    pub camera: Option<CameraInput>,
}

/// One trial's outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialRecord {
    /// Its index among [`EvaluationConfig::units`].
    pub unit: usize,
    /// The method's name.
    pub method: String,
    /// The path.
    pub depth: Depth,
    /// The trial number on that path.
    pub trial: usize,
    /// Its pile's seed.
    pub seed: u64,
    /// Why it could not run (IK, physics), or `None`.
    pub failure: Option<String>,
    /// Whether it ended in a jam.
    pub jammed: bool,
    /// The primitive during which it jammed.
    #[serde(default)]
    pub jammed_on: Option<Primitive>,
    /// Whether the bucket reached the path's end.
    pub reached_end: bool,
    /// Primitives executed.
    pub actions: usize,
    /// Excavated mass after the lift (kg; 0 if jammed).
    pub mass_kg: f64,
    /// Mean distance to the closest path point after each primitive (cm; `None` without one).
    pub position_error_cm: Option<f64>,
    /// Mean |pitch - path pitch| there (deg).
    pub angle_error_deg: Option<f64>,
    /// Mean height of the bucket above its closest path point (cm; negative: below): how far
    /// a controller rides over the path rather than in it.
    #[serde(default)]
    pub height_above_path_cm: Option<f64>,
    /// The paper's weight per action (g): the mass over the actions executed.
    pub grams_per_action: f64,
    /// Mean wall time of a decision (s).
    pub decision_s: f64,
    /// Wall time of the whole trial: pile, approach, episode, lift and log (s).
    #[serde(default)]
    pub wall_s: f64,
    /// Its log, relative to the evaluation's folder.
    pub log: String,
    /// Per primitive a planner chose: the contact force |F| (N) its plan predicted after that
    /// primitive, and the |F| measured after it (how well the model foresees jams; empty for
    /// the baselines and in records of older runs).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub forces: Vec<[f64; 2]>,
    /// Its reference path's waypoints, drawn on its pile (empty if it failed before, and in
    /// records of older runs).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reference: Vec<Waypoint>,
}

/// What an evaluation (or a shard of one) ran.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSummary {
    /// Which trials this covers.
    pub shard: Shard,
    /// Its trials in index order.
    pub trials: Vec<TrialRecord>,
}

/// A decision as the trial's log keeps it (`/rocks/plan`).
#[derive(Serialize)]
struct PlanMessage<'a> {
    step: usize,
    action: Option<Primitive>,
    decision_s: f64,
    objective: Option<f64>,
    sequence: Option<&'a [Primitive]>,
    /// Predicted `[x, y, z, pitch, fx, fy, fz]` after each primitive of the sequence.
    predicted: Option<Vec<[f64; 7]>>,
}

const PLAN_TOPIC: &str = "/rocks/plan";
const PLAN_SCHEMA: &str = r#"{"title": "excavo.rocks.Plan", "description": "One decision of a trial: the primitive chosen at a step, the decision's wall time (s) and, for a planner, the best sequence, its objective J and its predicted states [x, y, z, pitch, fx, fy, fz]", "type": "object", "properties": {"step": {"type": "integer"}, "action": {"type": ["string", "null"]}, "decision_s": {"type": "number"}, "objective": {"type": ["number", "null"]}, "sequence": {"type": ["array", "null"], "items": {"type": "string"}}, "predicted": {"type": ["array", "null"], "items": {"type": "array", "items": {"type": "number"}}}}}"#;

/// Each decision: its wall time (s), the primitive and the planner's plan.
type Decisions = Vec<(f64, Option<Primitive>, Option<Plan>)>;

/// A controller whose decisions are timed and kept.
struct Recorded<'a> {
    inner: &'a mut dyn Controller,
    decisions: Decisions,
}

impl Controller for Recorded<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }

    fn history_len(&self) -> usize {
        self.inner.history_len()
    }

    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>> {
        let start = Instant::now();
        let action = self.inner.decide(history, path)?;
        let seconds = start.elapsed().as_secs_f64();
        self.decisions.push((seconds, action, self.inner.last_plan().cloned()));
        Ok(action)
    }
}

/// The log file of trial `unit`.
pub fn log_name(config: &EvaluationConfig, unit: &TrialUnit) -> String {
    let method = config.methods[unit.method].name().replace([' ', '/', '='], "-");
    format!("trials/{method}/{:?}-{:03}.mcap", unit.depth, unit.trial).to_lowercase()
}

/// Runs trial `index` of `config` in a world built from `world`, logging it under `dir`. An
/// error of the world (IK, physics) is a failed trial; a config or model error is an error.
pub fn run_trial(
    config: &EvaluationConfig,
    world: &RocksConfig,
    learned: Option<LearnedModel<'_>>,
    index: usize,
    dir: &Path,
) -> Result<TrialRecord> {
    let unit = record_unit(config, index)?;
    let method = &config.methods[unit.method];
    let seed = config.pile_seed(unit.depth, unit.trial);
    let log = log_name(config, &unit);
    let mut record = TrialRecord {
        unit: index,
        method: method.name(),
        depth: unit.depth,
        trial: unit.trial,
        seed,
        failure: None,
        jammed: false,
        jammed_on: None,
        reached_end: false,
        actions: 0,
        mass_kg: 0.0,
        position_error_cm: None,
        angle_error_deg: None,
        height_above_path_cm: None,
        grams_per_action: 0.0,
        decision_s: 0.0,
        wall_s: 0.0,
        log: log.clone(),
        forces: Vec::new(),
        reference: Vec::new(),
    };
    let started = Instant::now();
    let cost = config.cost;
    let params = world.primitives;
    let slot = SnapshotSlot::default();
    // What the controller is; the model is built before the world, so a model error is an error.
    let mut model: Option<Box<dyn DynamicsModel + Send>> = match method {
        MethodConfig::Mpc { model: PlanningModel::Learned, .. } => {
            let l = learned.ok_or_else(|| Error::InvalidConfig {
                field: "methods".into(),
                reason: format!(
                    "`{}` plans over the learned model, and none is given",
                    method.name()
                ),
            })?;
            Some((l.build)()?)
        }
        MethodConfig::Mpc { model: PlanningModel::Kinematics, .. } => {
            Some(Box::new(KinematicModel::new(params)?))
        }
        MethodConfig::Mpc { model: PlanningModel::Oracle, .. } => {
            Some(Box::new(OracleModel::new(RocksWorld::new(*world, seed)?, slot.clone())))
        }
        _ => None,
    };
    let oracle = matches!(method, MethodConfig::Mpc { model: PlanningModel::Oracle, .. });
    let camera = if method.uses_learned_model() { learned.and_then(|l| l.camera) } else { None };
    let outcome = (|| -> Result<(Trajectory, Episode, Decisions, ReferencePath)> {
        let mut world_state = RocksWorld::new(*world, seed)?;
        let surface = world_state.path_surface(0.0);
        let path = dig_path(&config.path, unit.depth, 0.0, &surface)?;
        let approach = world_state.move_to(path.at(0.0), 0.05, Stream::Discard)?;
        if approach.jammed {
            return Err(Error::Plant("the approach to the path's start jammed".into()));
        }
        let mut controller: Box<dyn Controller> = match method {
            MethodConfig::Follow => Box::new(Follow::new(params, cost)),
            MethodConfig::ClosedLoop => Box::new(ClosedLoop::new(params, cost)),
            MethodConfig::OpenLoop => {
                Box::new(OpenLoop::plan(&world_state.state(), &path, params, cost, &config.episode))
            }
            MethodConfig::Mpc { planner, .. } => {
                let planner = planner.build(seed ^ ((unit.method as u64) << 48))?;
                let model = model.take().ok_or_else(|| Error::Plant("no model".into()))?;
                Box::new(MpcController::new(planner, model, cost)?)
            }
        };
        let capture = if config.images { Capture::WithImage } else { Capture::StateOnly };
        let mut plant = RocksPlant::new(world_state, camera).recording(capture);
        let mut recorded = Recorded { inner: controller.as_mut(), decisions: Vec::new() };
        let episode = if oracle {
            let mut shared = OraclePlant { plant: &mut plant, slot: slot.clone() };
            run_episode(&mut shared, &mut recorded, &path, &config.episode)?
        } else {
            run_episode(&mut plant, &mut recorded, &path, &config.episode)?
        };
        let decisions = recorded.decisions;
        let trajectory = Trajectory {
            id: index as u32,
            seed,
            policy: method.name(),
            steps: plant.take_recording(),
            jammed: episode.jammed,
            mass: episode.mass,
        };
        Ok((trajectory, episode, decisions, path))
    })();
    let (trajectory, episode, decisions, path) = match outcome {
        Ok(done) => done,
        Err(e @ (Error::Plant(_) | Error::Sim(_) | Error::InvalidPath(_))) => {
            record.failure = Some(e.to_string());
            return Ok(record);
        }
        Err(e) => return Err(e),
    };
    record.reference = path.waypoints().to_vec();
    record.forces = predicted_and_measured_forces(&decisions, &episode);
    let actions = episode.actions.len();
    let measured = actions > 0;
    record.jammed = episode.jammed;
    record.jammed_on = episode.actions.last().copied().filter(|_| episode.jammed);
    record.reached_end = episode.reached_end;
    record.actions = actions;
    record.mass_kg = episode.mass;
    record.position_error_cm = measured.then(|| episode.mean_position_error_cm());
    record.angle_error_deg = measured.then(|| episode.mean_angle_error_deg());
    let above: Vec<f64> = episode.states[1..]
        .iter()
        .map(|s| 100.0 * (s.pose.z - path.closest(&s.pose).pose.z))
        .collect();
    record.height_above_path_cm = measured.then(|| above.iter().sum::<f64>() / above.len() as f64);
    record.grams_per_action = episode.grams_per_action();
    record.decision_s = if decisions.is_empty() {
        0.0
    } else {
        decisions.iter().map(|d| d.0).sum::<f64>() / decisions.len() as f64
    };
    // The log: the trajectory and, at each step, the decision taken from it.
    let file = dir.join(&log);
    create_parent(&file)?;
    let mut writer = RocksLogWriter::create(&file, world)?;
    let topic = writer.add_topic(PLAN_TOPIC, "excavo.rocks.Plan", PLAN_SCHEMA)?;
    let extra: Vec<_> = decisions
        .iter()
        .enumerate()
        .map(|(step, (seconds, action, plan))| {
            let message = PlanMessage {
                step,
                action: *action,
                decision_s: *seconds,
                objective: plan.as_ref().map(|p| p.objective),
                sequence: plan.as_ref().map(|p| p.actions.as_slice()),
                predicted: plan
                    .as_ref()
                    .map(|p| p.predicted.iter().map(crate::learned::state_array).collect()),
            };
            serde_json::to_value(&message)
                .map(|v| (topic, step, v))
                .map_err(|e| Error::Plant(format!("a plan message: {e}")))
        })
        .collect::<Result<_>>()?;
    writer.write_trajectory_with(&trajectory, &extra)?;
    writer.finish()?;
    record.wall_s = started.elapsed().as_secs_f64();
    Ok(record)
}

/// The record of trial `index` kept in `dir` by an earlier run, if it is there and is that trial.
fn finished_trial(config: &EvaluationConfig, index: usize, dir: &Path) -> Option<TrialRecord> {
    let unit = config.unit(index)?;
    let bytes = std::fs::read(dir.join(record_name(config, &unit))).ok()?;
    let record: TrialRecord = serde_json::from_slice(&bytes).ok()?;
    let same = record.unit == index
        && record.method == config.methods[unit.method].name()
        && record.seed == config.pile_seed(unit.depth, unit.trial);
    same.then_some(record)
}

/// Runs trial `index` and keeps its record beside its log (written after the log, atomically:
/// a record means the trial is complete).
fn run_and_keep(
    config: &EvaluationConfig,
    world: &RocksConfig,
    learned: Option<LearnedModel<'_>>,
    index: usize,
    dir: &Path,
) -> Result<TrialRecord> {
    let record = run_trial(config, world, learned, index, dir)?;
    let unit = record_unit(config, index)?;
    let file = dir.join(record_name(config, &unit));
    create_parent(&file)?;
    let json = serde_json::to_vec_pretty(&record)
        .map_err(|e| Error::Plant(format!("trial {index}'s record: {e}")))?;
    excavo_sim::stage::write_atomic(&file, &json)?;
    Ok(record)
}

/// |F| predicted by each executed decision's plan for the state after its first primitive,
/// beside |F| measured in that state. Decision `k` chose action `k`, which led to state `k + 1`.
fn predicted_and_measured_forces(decisions: &Decisions, episode: &Episode) -> Vec<[f64; 2]> {
    decisions
        .iter()
        .zip(&episode.states[1..])
        .filter_map(|((_, action, plan), measured)| {
            let plan = plan
                .as_ref()
                .filter(|p| action.is_some() && p.actions.first() == action.as_ref())?;
            let first = plan.predicted.first()?;
            Some([first.force_norm(), measured.force_norm()])
        })
        .collect()
}

/// Trial `index`'s unit, or the config error that it is not one.
fn record_unit(config: &EvaluationConfig, index: usize) -> Result<TrialUnit> {
    config.unit(index).ok_or_else(|| Error::InvalidConfig {
        field: "trial".into(),
        reason: format!("index {index} of {} trials", config.unit_count()),
    })
}

/// Creates the folder `file` is written into.
fn create_parent(file: &Path) -> Result<()> {
    match file.parent() {
        Some(parent) => std::fs::create_dir_all(parent)
            .map_err(|e| Error::Plant(format!("creating {}: {e}", parent.display()))),
        None => Ok(()),
    }
}

/// The record file of trial `unit`, beside its log.
fn record_name(config: &EvaluationConfig, unit: &TrialUnit) -> String {
    let log = log_name(config, unit);
    format!("{}.json", log.trim_end_matches(".mcap"))
}

/// Runs `shard`'s trials of `config` on `config.threads` worlds at once, logging under `dir`;
/// a trial whose record an earlier run left in `dir` is read back, not rerun (an interrupted
/// evaluation resumes). The learned model is built and checked against the world first, so
/// that a model that cannot read it is an error before any trial. `progress` counts trials.
pub fn evaluate(
    config: &EvaluationConfig,
    world: &RocksConfig,
    learned: Option<LearnedModel<'_>>,
    shard: Shard,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<EvaluationSummary> {
    config.validate(world)?;
    if let Some(l) = learned {
        check_model_reads_the_world(l, world, config.pile_seed(Depth::Shallow, 0))?;
    }
    let ids: Vec<usize> = (0..config.unit_count()).filter(|i| shard.owns(*i)).collect();
    let n = ids.len();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<TrialRecord>>>> =
        Mutex::new((0..n).map(|_| None).collect());
    let finished = AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::scope(|scope| {
        for _ in 0..config.threads.min(n) {
            let (next, ids, results, finished, tx) = (&next, &ids, &results, &finished, tx.clone());
            scope.spawn(move || {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = ids.get(k) else { break };
                    let r = finished_trial(config, i, dir)
                        .map_or_else(|| run_and_keep(config, world, learned, i, dir), Ok);
                    let failed = r.is_err();
                    results.lock().unwrap_or_else(|p| p.into_inner())[k] = Some(r);
                    finished.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send(());
                    if failed {
                        // Stop handing out trials: the error is returned below.
                        next.store(n, Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
        drop(tx);
        for () in rx {
            progress(Progress::new(finished.load(Ordering::Relaxed) as u64, n as u64, "trials"));
        }
    });
    let mut trials = Vec::with_capacity(n);
    for r in results.into_inner().unwrap_or_else(|p| p.into_inner()).into_iter().flatten() {
        trials.push(r?);
    }
    if trials.len() != n {
        return Err(Error::Plant(format!("only {} of {n} trials finished", trials.len())));
    }
    Ok(EvaluationSummary { shard, trials })
}

/// Builds the learned model and predicts one step from the world's first observation (with the
/// camera input it reads): a model whose modalities, image size or statistics do not fit the
/// world is an error here, before any trial runs.
pub fn check_model_reads_the_world(
    learned: LearnedModel<'_>,
    world: &RocksConfig,
    seed: u64,
) -> Result<()> {
    let mut model = (learned.build)()?;
    let mut plant = RocksPlant::new(RocksWorld::new(*world, seed)?, learned.camera);
    let (state, image) = crate::mpc::Plant::observe(&mut plant)?;
    let images = image.map(|i| vec![i]);
    let history = History::padded(&[state], images.as_deref(), model.history_len())?;
    model.predict(&history, &[Primitive::XMinus], 1).map_err(|e| Error::InvalidConfig {
        field: "model".into(),
        reason: format!("it does not read this world's observations: {e}"),
    })?;
    Ok(())
}

/// Joins the summaries of shards `0/N .. N-1/N` of one evaluation into the unsharded summary.
pub fn merge(config: &EvaluationConfig, shards: &[EvaluationSummary]) -> Result<EvaluationSummary> {
    let count = shards.len() as u32;
    let mut seen = BTreeSet::new();
    for s in shards {
        if s.shard.count() != count || !seen.insert(s.shard.index()) {
            return Err(Error::InvalidConfig {
                field: "shards".into(),
                reason: format!("need shards 0/{count} .. {}/{count}, each once", count.max(1) - 1),
            });
        }
    }
    let mut trials: Vec<TrialRecord> = shards.iter().flat_map(|s| s.trials.clone()).collect();
    trials.sort_by_key(|t| t.unit);
    let found: Vec<usize> = trials.iter().map(|t| t.unit).collect();
    let expected: Vec<usize> = (0..config.unit_count()).collect();
    if found != expected {
        return Err(Error::Plant(format!(
            "the shards hold trials {found:?}, the evaluation has {}",
            expected.len()
        )));
    }
    Ok(EvaluationSummary { shard: Shard::WHOLE, trials })
}
