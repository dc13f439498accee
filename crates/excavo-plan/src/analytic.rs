//! An analytic model of the primitives, for tests and as a baseline planner model: the bucket
//! moves by each primitive's nominal displacement, and the contact force grows with the depth `d`
//! of the bucket below the pile surface — upward support `k_s d`, plus drag opposing a Cartesian
//! move, `k_d d (1 + (d / d_lock)^8)`, which rises steeply where rocks lock around the bucket; a
//! wiggle loosens them, so the move right after it meets only `wiggle_relief` of the drag (the
//! paper's premise).
//!
//! [`AnalyticPlant`] executes primitives with the same physics and halts on a large force, as
//! the Franka's safety controller does: a simple world for the MPC loop's tests.

use excavo_sim::rocks::{BucketState, Primitive, PrimitiveParams};
use serde::{Deserialize, Serialize};

use crate::model::{DynamicsModel, History, TreeStates, check_sequences};
use crate::mpc::{Executed, Plant};
use crate::{Error, Result};

/// The analytic model's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalyticConfig {
    /// The primitives.
    pub primitives: PrimitiveParams,
    /// Pile surface height (m) at x = `surface_x0 + i * surface_dx`, linear between samples,
    /// constant beyond.
    pub surface: Vec<f64>,
    /// x of the first surface sample (m).
    pub surface_x0: f64,
    /// Spacing of the surface samples (m).
    pub surface_dx: f64,
    /// Upward force per metre of depth (N/m).
    pub support_stiffness: f64,
    /// Drag against a move per metre of depth (N/m).
    pub drag_stiffness: f64,
    /// Depth at which the drag has doubled (m): the locking depth.
    pub lock_depth: f64,
    /// Fraction of the drag (and, during the wiggle, of the support) left after a wiggle.
    pub wiggle_relief: f64,
}

impl AnalyticConfig {
    /// A flat pile surface at height `z`. Our defaults: 150 N/m support, 300 N/m drag locking at
    /// 6.5 cm, so a move meets about 10 N at 3 cm, 29 N at 6 cm, 60 N at 7 cm and 390 N at 9 cm,
    /// and 10 % of the drag right after a wiggle.
    pub fn flat(z: f64) -> Self {
        Self {
            primitives: PrimitiveParams::default(),
            surface: vec![z],
            surface_x0: 0.0,
            surface_dx: 1.0,
            support_stiffness: 150.0,
            drag_stiffness: 300.0,
            lock_depth: 0.065,
            wiggle_relief: 0.1,
        }
    }

    /// The surface height at `x`.
    pub fn surface_z(&self, x: f64) -> f64 {
        let u = ((x - self.surface_x0) / self.surface_dx).max(0.0);
        let i = (u.floor() as usize).min(self.surface.len() - 1);
        let j = (i + 1).min(self.surface.len() - 1);
        let t = (u - i as f64).clamp(0.0, 1.0);
        self.surface[i] + t * (self.surface[j] - self.surface[i])
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        self.primitives.validate()?;
        let finite = [
            self.surface_x0,
            self.surface_dx,
            self.support_stiffness,
            self.drag_stiffness,
            self.wiggle_relief,
        ];
        if self.surface.is_empty()
            || self.surface.iter().chain(&finite).any(|v| !v.is_finite())
            || self.surface_dx <= 0.0
            || self.lock_depth <= 0.0
            || self.support_stiffness < 0.0
            || self.drag_stiffness < 0.0
            || !(0.0..=1.0).contains(&self.wiggle_relief)
        {
            return Err(Error::InvalidConfig {
                field: "analytic".into(),
                reason: "surface samples needed; values finite; stiffnesses >= 0; relief in [0, 1]"
                    .into(),
            });
        }
        Ok(())
    }

    /// The state after `p` from `s`; `loosened` when the previous primitive was a wiggle.
    pub fn step(&self, s: &BucketState, p: Primitive, loosened: bool) -> BucketState {
        let pose = s.pose.offset(self.primitives.displacement(p));
        let depth = (self.surface_z(pose.x) - pose.z).max(0.0);
        let mut force = [0.0, 0.0, self.support_stiffness * depth];
        match p {
            Primitive::Wiggle => force[2] *= self.wiggle_relief,
            Primitive::PitchPlus | Primitive::PitchMinus => {}
            _ => {
                let d = self.primitives.displacement(p);
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let relief = if loosened { self.wiggle_relief } else { 1.0 };
                let drag = relief
                    * self.drag_stiffness
                    * depth
                    * (1.0 + (depth / self.lock_depth).powi(8));
                for (f, di) in force.iter_mut().zip(&d[..3]) {
                    *f -= drag * di / norm;
                }
            }
        }
        BucketState { pose, force }
    }
}

/// The analytic model as a [`DynamicsModel`] (history length 1: it needs only the current state).
#[derive(Clone, Debug, PartialEq)]
pub struct AnalyticModel {
    config: AnalyticConfig,
}

impl AnalyticModel {
    /// A model with `config`.
    pub fn new(config: AnalyticConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The configuration.
    pub fn config(&self) -> &AnalyticConfig {
        &self.config
    }
}

impl DynamicsModel for AnalyticModel {
    fn name(&self) -> &'static str {
        "analytic"
    }

    fn history_len(&self) -> usize {
        1
    }

    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        check_sequences(sequences, k)?;
        let mut out = Vec::with_capacity(sequences.len());
        let loosened = history.last_action == Some(Primitive::Wiggle);
        for seq in sequences.chunks(k) {
            let (mut s, mut loose) = (*history.current(), loosened);
            for &p in seq {
                s = self.config.step(&s, p, loose);
                loose = p == Primitive::Wiggle;
                out.push(s);
            }
        }
        Ok(out)
    }

    fn predict_tree(&mut self, history: &History, depth: usize) -> Result<TreeStates> {
        let mut levels: Vec<Vec<BucketState>> = Vec::with_capacity(depth);
        let loosened = history.last_action == Some(Primitive::Wiggle);
        // (state, reached by a wiggle) of every node of the previous level.
        let mut parents = vec![(*history.current(), loosened)];
        for _ in 0..depth {
            let next: Vec<(BucketState, bool)> = parents
                .iter()
                .flat_map(|(s, loose)| {
                    Primitive::ALL.map(|p| (self.config.step(s, p, *loose), p == Primitive::Wiggle))
                })
                .collect();
            levels.push(next.iter().map(|(s, _)| *s).collect());
            parents = next;
        }
        Ok(TreeStates { levels })
    }
}

/// A world that executes primitives with the analytic physics: nominal motion, depth-dependent
/// force, a halt when `|F|` exceeds `jam_force` (the bucket stays where the motion began), and
/// the excavated mass as the material swept below the surface (bucket width x depth x distance
/// x bulk density).
#[derive(Clone, Debug, PartialEq)]
pub struct AnalyticPlant {
    config: AnalyticConfig,
    state: BucketState,
    /// Force that halts execution (N).
    pub jam_force: f64,
    /// Bucket width (m) and bulk density (kg/m^3) for the mass.
    pub width_density: (f64, f64),
    swept_area: f64,
    loosened: bool,
}

impl AnalyticPlant {
    /// A plant starting at `start` (our defaults: jam above 60 N, a 10 cm bucket, wood chips at
    /// 350 kg/m^3).
    pub fn new(config: AnalyticConfig, start: BucketState) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            state: start,
            jam_force: 60.0,
            width_density: (0.10, 350.0),
            swept_area: 0.0,
            loosened: false,
        })
    }
}

impl Plant for AnalyticPlant {
    fn observe(&mut self) -> Result<(BucketState, Option<Vec<f32>>)> {
        Ok((self.state, None))
    }

    fn execute(&mut self, action: Primitive) -> Result<Executed> {
        let next = self.config.step(&self.state, action, self.loosened);
        self.loosened = action == Primitive::Wiggle;
        let jammed = next.force_norm() > self.jam_force;
        if jammed {
            self.state.force = next.force;
        } else {
            let depth = (self.config.surface_z(next.pose.x) - next.pose.z).max(0.0);
            self.swept_area += depth * (next.pose.x - self.state.pose.x).abs();
            self.state = next;
        }
        Ok(Executed { state: self.state, image: None, jammed })
    }

    fn finish(&mut self) -> Result<f64> {
        let (width, density) = self.width_density;
        Ok(self.swept_area * width * density)
    }
}
