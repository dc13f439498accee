//! The MPC loop, generic over a plant: observe, decide, execute the first action, repeat until
//! the path's end, a jam, or the action limit; then the plant lifts open loop and reports the
//! excavated mass (a jammed trial weighs 0, as in the paper).

use excavo_sim::rocks::{BucketState, Primitive};
use serde::{Deserialize, Serialize};

use crate::cost::CostConfig;
use crate::model::{DynamicsModel, History};
use crate::path::ReferencePath;
use crate::planner::{Plan, PlanContext, PlanStats, Planner};
use crate::{Error, Result};

/// What executing one primitive returned.
#[derive(Clone, Debug, PartialEq)]
pub struct Executed {
    /// The state after it (where the arm halted, on a jam).
    pub state: BucketState,
    /// The camera image after it, if the plant has a camera.
    pub image: Option<Vec<f32>>,
    /// The safety controller halted the arm on a large contact force.
    pub jammed: bool,
}

/// Anything that executes primitives: the simulated rocks world, later the real arm.
pub trait Plant {
    /// The current state (and image, if any).
    fn observe(&mut self) -> Result<(BucketState, Option<Vec<f32>>)>;
    /// Executes one primitive.
    fn execute(&mut self, action: Primitive) -> Result<Executed>;
    /// Lifts the bucket open loop and returns the excavated mass (kg).
    fn finish(&mut self) -> Result<f64>;
}

/// Chooses the next primitive from the history; `None` ends the episode (an open-loop plan
/// that has run out).
pub trait Controller {
    /// A short name for reports.
    fn name(&self) -> String;
    /// The history length it needs.
    fn history_len(&self) -> usize;
    /// The next primitive.
    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>>;
    /// The plan behind the last decision, for a planner (logs show what it expected).
    fn last_plan(&self) -> Option<&Plan> {
        None
    }
}

/// A planner over a model, replanning at every step.
pub struct MpcController<P, M> {
    /// The search.
    pub planner: P,
    /// The model it searches over.
    pub model: M,
    /// The objective.
    pub cost: CostConfig,
    /// The last decision's plan.
    pub last_plan: Option<Plan>,
    /// What all decisions used.
    pub total: PlanStats,
}

impl<P: Planner, M: DynamicsModel> MpcController<P, M> {
    /// A controller planning with `planner` over `model`.
    pub fn new(planner: P, model: M, cost: CostConfig) -> Result<Self> {
        cost.validate()?;
        Ok(Self { planner, model, cost, last_plan: None, total: PlanStats::default() })
    }
}

impl<P: Planner, M: DynamicsModel> Controller for MpcController<P, M> {
    fn name(&self) -> String {
        format!("{} / {}", self.planner.name(), self.model.name())
    }

    fn history_len(&self) -> usize {
        self.model.history_len()
    }

    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>> {
        let ctx = PlanContext { history, path, cost: &self.cost };
        let plan = self.planner.plan(&mut self.model, &ctx)?;
        self.total.sequences += plan.stats.sequences;
        self.total.model_steps += plan.stats.model_steps;
        self.total.model_calls += plan.stats.model_calls;
        let first = plan.actions.first().copied();
        self.last_plan = Some(plan);
        Ok(first)
    }

    fn last_plan(&self) -> Option<&Plan> {
        self.last_plan.as_ref()
    }
}

/// When an episode stops.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Most primitives executed.
    pub max_actions: usize,
    /// The path counts as done once the bucket's progress reaches this.
    pub end_progress: f64,
}

impl Default for EpisodeConfig {
    /// Our choice: 60 primitives, done at 98 % of the path.
    fn default() -> Self {
        Self { max_actions: 60, end_progress: 0.98 }
    }
}

/// One executed trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// The controller.
    pub controller: String,
    /// The primitives executed.
    pub actions: Vec<Primitive>,
    /// The state after each (the first entry is the start).
    pub states: Vec<BucketState>,
    /// Whether the trial ended in a jam.
    pub jammed: bool,
    /// Whether the bucket reached the path's end.
    pub reached_end: bool,
    /// Position distance (m) to the closest path point after each primitive.
    pub position_errors: Vec<f64>,
    /// |pitch - path pitch| (rad) there.
    pub angle_errors: Vec<f64>,
    /// Excavated mass (kg); 0 for a jammed trial.
    pub mass: f64,
}

impl Episode {
    /// Mean position error (cm).
    pub fn mean_position_error_cm(&self) -> f64 {
        100.0 * mean(&self.position_errors)
    }

    /// Mean angle error (deg).
    pub fn mean_angle_error_deg(&self) -> f64 {
        mean(&self.angle_errors).to_degrees()
    }

    /// Excavated mass per action (g), the paper's Table II metric.
    pub fn grams_per_action(&self) -> f64 {
        1000.0 * self.mass / self.actions.len().max(1) as f64
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// Runs one trial of `controller` on `plant` along `path`.
pub fn run_episode(
    plant: &mut dyn Plant,
    controller: &mut dyn Controller,
    path: &ReferencePath,
    config: &EpisodeConfig,
) -> Result<Episode> {
    let (start, image) = plant.observe()?;
    let mut states = vec![start];
    let mut images: Option<Vec<Vec<f32>>> = image.map(|im| vec![im]);
    let mut episode = Episode {
        controller: controller.name(),
        actions: Vec::new(),
        states: Vec::new(),
        jammed: false,
        reached_end: false,
        position_errors: Vec::new(),
        angle_errors: Vec::new(),
        mass: 0.0,
    };
    let l = controller.history_len();
    while episode.actions.len() < config.max_actions {
        let current = states[states.len() - 1];
        if path.closest(&current.pose).progress >= config.end_progress {
            episode.reached_end = true;
            break;
        }
        let history =
            History::padded(&states, images.as_deref(), l)?.after(episode.actions.last().copied());
        let Some(action) = controller.decide(&history, path)? else { break };
        let done = plant.execute(action)?;
        if done.state.pose.to_array().iter().chain(&done.state.force).any(|v| !v.is_finite()) {
            return Err(Error::Plant(format!(
                "non-finite state after {action:?}: {:?}",
                done.state
            )));
        }
        let closest = path.closest(&done.state.pose);
        let p = done.state.pose;
        episode.position_errors.push(
            ((p.x - closest.pose.x).powi(2)
                + (p.y - closest.pose.y).powi(2)
                + (p.z - closest.pose.z).powi(2))
            .sqrt(),
        );
        episode.angle_errors.push((p.pitch - closest.pose.pitch).abs());
        episode.actions.push(action);
        states.push(done.state);
        match (&mut images, done.image) {
            (Some(ims), Some(im)) => ims.push(im),
            (Some(_), None) => {
                return Err(Error::Plant("the camera stopped delivering images".into()));
            }
            _ => {}
        }
        if done.jammed {
            episode.jammed = true;
            break;
        }
    }
    if !episode.reached_end && !episode.jammed {
        let last = states[states.len() - 1];
        episode.reached_end = path.closest(&last.pose).progress >= config.end_progress;
    }
    if !episode.jammed {
        episode.mass = plant.finish()?;
    }
    episode.states = states;
    Ok(episode)
}
