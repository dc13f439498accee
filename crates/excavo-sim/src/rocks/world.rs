//! The rock world on rapier: a bin, a settled pile of random rock hulls, and the bucket carried
//! by the Franka through a Cartesian spring-damper that is the joint impedance seen at the tool.
//!
//! The bucket is one rigid body (free in x, y, z and pitch, its other rotations locked). Each
//! physics step pulls it toward the commanded pose with `K (p_cmd - p) + D (v_cmd - v)`, where `K`
//! is the x, y, z, pitch block of `(J K_q^-1 J^T)^-1` at the commanded configuration (`K_q` the
//! paper's 100 N m / rad on every joint) and `D` critically damps each axis. Gravity on the bucket
//! is compensated, as the Franka's controller does. The contact force is what the rocks, floor and
//! walls did to the bucket over the step, from its momentum change less the drive's force, and
//! the sensor reports its moving average. By default a primitive moves the command from where the
//! previous one left it (not from the measured pose; see [`CommandAnchor`]), so a blocked bucket
//! falls behind, the spring loads and the force grows, until the halt threshold stops the arm:
//! the jam.

use nalgebra::Matrix4;
use rand::RngExt;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::camera::{Camera, HeightImage, HeightMap, Object, RayScene, RgbImage};
use super::config::{CommandAnchor, RocksConfig};
use super::franka::{Arm, PANDA_READY, bucket_isometry};
use super::primitive::{BucketPose, BucketState, Primitive};
use super::record::TrajectoryStep;
use super::scene::{Part, bin_parts, bucket_parts, inside_bucket, random_rock};
use crate::{Error, Result, rng_from_seed};

/// One rock of the pile.
#[derive(Clone, Debug)]
pub struct Rock {
    /// Its body.
    pub body: RigidBodyHandle,
    /// Its shape (one hull, or the boxes of a concave block) and colour.
    pub parts: Vec<Part>,
    /// Mass (kg).
    pub mass: f64,
}

/// A rock to drop into the bin: its parts (body frame) and its starting pose.
#[derive(Clone, Debug)]
pub struct PlacedRock {
    /// Its parts.
    pub parts: Vec<Part>,
    /// Where it starts.
    pub pose: Pose,
}

/// Longest [`RocksWorld::hold`] (s).
pub const MAX_HOLD_S: f64 = 600.0;

/// Whether a motion keeps every physics step in [`Execution::stream`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stream {
    /// Only the states before and after (the usual case).
    Discard,
    /// Every physics step too, for high-rate recording and figures.
    Keep,
}

/// Whether a recorded state carries the overhead camera image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Capture {
    /// Pose and contact force only.
    StateOnly,
    /// With the rendered colour and height images (a few milliseconds).
    WithImage,
}

/// One physics step of a primitive, for high-rate recording.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StreamSample {
    /// World time (s).
    pub time: f64,
    /// The commanded pose.
    pub command: BucketPose,
    /// The measured state.
    pub state: BucketState,
}

/// What executing one primitive (or one open-loop motion) did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Execution {
    /// The primitive, or `None` for an open-loop motion.
    pub action: Option<Primitive>,
    /// The state before.
    pub before: BucketState,
    /// The state after (at the halt if it jammed).
    pub after: BucketState,
    /// The filtered force crossed the halt threshold and the arm stopped.
    pub jammed: bool,
    /// The largest filtered force magnitude seen (N).
    pub peak_force: f64,
    /// Simulated time taken (s).
    pub duration: f64,
    /// Every physics step, when asked for.
    pub stream: Vec<StreamSample>,
}

/// The outcome of the open-loop lift.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lift {
    /// Mass of the rocks held in the bucket after the lift (kg); 0 if the lift jammed.
    pub mass: f64,
    /// How many rocks that is.
    pub rocks: usize,
    /// The lift itself jammed.
    pub jammed: bool,
}

/// Moving average of the last `n` contact forces.
#[derive(Clone, Debug)]
struct ForceFilter {
    samples: Vec<[f64; 3]>,
    next: usize,
    filled: usize,
}

impl ForceFilter {
    fn new(n: usize) -> Self {
        Self { samples: vec![[0.0; 3]; n.max(1)], next: 0, filled: 0 }
    }

    fn push(&mut self, f: [f64; 3]) {
        self.samples[self.next] = f;
        self.next = (self.next + 1) % self.samples.len();
        self.filled = (self.filled + 1).min(self.samples.len());
    }

    fn mean(&self) -> [f64; 3] {
        if self.filled == 0 {
            return [0.0; 3];
        }
        let mut m = [0.0; 3];
        for s in &self.samples[..self.filled] {
            for k in 0..3 {
                m[k] += s[k];
            }
        }
        m.map(|v| v / self.filled as f64)
    }
}

/// The zhu-rocks world; see the module docs.
pub struct RocksWorld {
    config: RocksConfig,
    arm: Arm,
    camera: Camera,
    world: PhysicsWorld,
    seed: u64,
    bin: Vec<Part>,
    bucket_parts: Vec<Part>,
    bucket: RigidBodyHandle,
    rocks: Vec<Rock>,
    q: Vec<f64>,
    command: BucketPose,
    stiffness: Matrix4<f64>,
    damping: Matrix4<f64>,
    force: ForceFilter,
    time: f64,
    steps: u64,
    halted: bool,
}

/// Everything of a [`RocksWorld`] that evolves: the physics sets, the arm's configuration and
/// command, the impedance, the force filter, the clock and the halt. [`RocksWorld::restore`]
/// puts a world back exactly where [`RocksWorld::snapshot`] took it (a model-free planner's
/// "what if").
#[derive(Clone)]
pub struct RocksSnapshot {
    seed: u64,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    q: Vec<f64>,
    command: BucketPose,
    stiffness: Matrix4<f64>,
    damping: Matrix4<f64>,
    force: ForceFilter,
    time: f64,
    steps: u64,
    halted: bool,
}

/// rapier's length unit (m): a typical object is a tenth of a metre.
const LENGTH_UNIT: f32 = 0.1;

/// Physics steps per world step while the dropped pile settles.
const SETTLE_SUBSTEPS: f64 = 4.0;

/// Rounds of the settled check (each half a second, every rock awake).
const SETTLE_CHECKS: usize = 4;

/// Largest rock displacement over a settled check's half second (m).
const SETTLED_MOVE: f64 = 1e-3;

/// Physics steps between updates of which rocks are simulated.
const ACTIVITY_INTERVAL: u64 = 3;

fn f(v: f32) -> f64 {
    f64::from(v)
}

fn v3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

/// Steps `world` until every rock sleeps (checked every 60 steps) or `steps` have run;
/// whether they all sleep.
fn settle(world: &mut PhysicsWorld, rocks: &[Rock], steps: usize) -> bool {
    for s in 0..steps {
        world.step();
        if s % 60 == 59 && rocks.iter().all(|r| world.bodies[r.body].is_sleeping()) {
            return true;
        }
    }
    false
}

impl RocksConfig {
    /// Checks that `arm` reaches the home pose within its joint limits (inverse kinematics from
    /// the Panda's ready pose, as [`RocksWorld::reset`] does).
    pub fn check_reachable(&self, arm: &Arm) -> Result<()> {
        arm.ik(&bucket_isometry(&self.home), &PANDA_READY)
            .map(|_| ())
            .map_err(|e| Error::invalid_config("home", e.to_string()))
    }
}

/// The random pile of `seed`: `config.rocks.count` rocks dropped in layers over the bin, in
/// random orientations.
pub fn random_pile(config: &RocksConfig, seed: u64) -> Vec<PlacedRock> {
    let c = config;
    let mut rng = rng_from_seed(seed);
    let [cx, cy] = c.bin.center;
    let [lx, ly] = c.bin.inner;
    let cell = 1.05 * c.rocks.size[1];
    let nx = ((lx / cell).floor() as usize).max(1);
    let ny = ((ly / cell).floor() as usize).max(1);
    let mut pile = Vec::with_capacity(c.rocks.count);
    for i in 0..c.rocks.count {
        let (parts, _) = random_rock(&c.rocks, &mut rng);
        let (layer, k) = (i / (nx * ny), i % (nx * ny));
        let (a, b) = (k % nx, k / nx);
        let jitter = 0.1 * cell;
        let x =
            cx - 0.5 * lx + (a as f64 + 0.5) * lx / nx as f64 + rng.random_range(-jitter..=jitter);
        let y =
            cy - 0.5 * ly + (b as f64 + 0.5) * ly / ny as f64 + rng.random_range(-jitter..=jitter);
        let z = 0.5 * cell + 0.005 + layer as f64 * cell;
        let axis: [f64; 3] =
            std::array::from_fn(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
        pile.push(PlacedRock {
            parts,
            pose: Pose::new(v3(x, y, z), v3(axis[0], axis[1], axis[2])),
        });
    }
    pile
}

impl RocksWorld {
    /// A world with the Panda of `assets/franka/panda_bucket.urdf` and a pile settled from `seed`.
    pub fn new(config: RocksConfig, seed: u64) -> Result<Self> {
        Self::with_arm(config, Arm::panda_bucket(), seed)
    }

    /// A world whose bucket is carried by `arm` (its tool frame is the bucket frame).
    pub fn with_arm(config: RocksConfig, arm: Arm, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut world = Self {
            camera: Camera::new(config.camera),
            bin: bin_parts(&config.bin),
            bucket_parts: bucket_parts(&config.bucket),
            config,
            arm,
            world: PhysicsWorld::new(),
            seed,
            bucket: RigidBodyHandle::invalid(),
            rocks: Vec::new(),
            q: Vec::new(), // set by `reset`, which also checks that home is reachable
            command: config.home,
            stiffness: Matrix4::zeros(),
            damping: Matrix4::zeros(),
            force: ForceFilter::new(1),
            time: 0.0,
            steps: 0,
            halted: false,
        };
        world.reset(seed)?;
        Ok(world)
    }

    /// Drops and settles a new pile from `seed` and puts the bucket back at its home pose, as
    /// the paper's operators re-randomised the pile between trials.
    pub fn reset(&mut self, seed: u64) -> Result<()> {
        let pile = random_pile(&self.config, seed);
        self.seed = seed;
        self.reset_with(pile)
    }

    /// Drops and settles `pile` (a constructed scene: rocks at chosen poses) and puts the bucket
    /// back at its home pose; [`RocksWorld::seed`] stays what it was.
    pub fn reset_with(&mut self, pile: Vec<PlacedRock>) -> Result<()> {
        let c = self.config;
        if pile.len() > super::MAX_ROCKS {
            return Err(Error::invalid_config(
                "pile",
                format!("{} rocks: at most {}", pile.len(), super::MAX_ROCKS),
            ));
        }
        let finite = |p: &Pose| {
            p.translation.is_finite() && p.rotation.is_finite() && p.rotation.is_normalized()
        };
        if let Some(i) = pile.iter().position(|r| r.parts.is_empty() || !finite(&r.pose)) {
            return Err(Error::invalid_config(
                format!("pile[{i}]"),
                "a rock needs at least one part and a finite pose",
            ));
        }
        let (q, _) = self.arm.ik(&bucket_isometry(&c.home), &PANDA_READY)?;
        self.q = q;
        self.time = 0.0;
        self.halted = false;
        self.command = c.home;
        self.force = ForceFilter::new((c.bucket.force_window / c.dt).round() as usize);
        let mut world = PhysicsWorld::new();
        world.gravity = v3(0.0, 0.0, -c.gravity);
        world.integration_parameters.dt = c.dt as f32;
        world.integration_parameters.num_solver_iterations = c.solver_iterations;
        // rapier scales its contact tolerances (2 cm prediction distance, 5 mm allowed
        // penetration at 1 m) by this; the rocks are centimetres.
        world.integration_parameters.length_unit = LENGTH_UNIT;
        for part in &self.bin {
            world.insert_collider(
                ColliderBuilder::new(part.collider_shape())
                    .position(part.local)
                    .friction(c.bin.friction as f32),
                None,
            );
        }
        let mut rocks = Vec::with_capacity(pile.len());
        for placed in pile {
            let body = world.insert_body(RigidBodyBuilder::dynamic().pose(placed.pose));
            for part in &placed.parts {
                world.insert_collider(
                    ColliderBuilder::new(part.collider_shape())
                        .position(part.local)
                        .density(c.rocks.density as f32)
                        .friction(c.rocks.friction as f32)
                        .restitution(c.rocks.restitution as f32),
                    Some(body),
                );
            }
            let mass = placed.parts.iter().map(Part::volume).sum::<f64>() * c.rocks.density;
            rocks.push(Rock { body, parts: placed.parts, mass });
        }
        // Falling rocks are fast: settle at a quarter of the step so that none tunnels.
        world.integration_parameters.dt = (c.dt / SETTLE_SUBSTEPS) as f32;
        let steps = (c.rocks.settle_time * SETTLE_SUBSTEPS / c.dt).round() as usize;
        let asleep = settle(&mut world, &rocks, steps);
        // A rock that bounced out of the bin (or lies on a wall's top) is taken away.
        let ([cx, cy], [lx, ly]) = (c.bin.center, c.bin.inner);
        let inside = |p: Vector| {
            (f(p.x) - cx).abs() < 0.5 * lx
                && (f(p.y) - cy).abs() < 0.5 * ly
                && f(p.z) < c.bin.wall_height
        };
        let count = rocks.len();
        rocks.retain(|r| {
            let keep = inside(world.bodies[r.body].translation());
            if !keep {
                world.remove_body(r.body);
            }
            keep
        });
        // Rocks that leant on a removed one, a pile still moving, or rocks that went to sleep
        // still tipping (rapier sleeps a body below 0.5 rad/s) settle again, all awake, until
        // half a second moves no rock by a millimetre: a sleeping rock whose support is gone
        // falls only when something wakes it, in the middle of a trial.
        if !asleep || rocks.len() < count {
            settle(&mut world, &rocks, steps);
        }
        // The check runs at the trials' step, whose contacts carry a tall pile a little softer.
        world.integration_parameters.dt = c.dt as f32;
        let check = (0.5 / c.dt).round() as usize;
        for _ in 0..SETTLE_CHECKS {
            let before: Vec<Vector> =
                rocks.iter().map(|r| world.bodies[r.body].translation()).collect();
            for r in &rocks {
                world.bodies[r.body].wake_up(true);
            }
            for _ in 0..check {
                world.step();
            }
            let moved = rocks
                .iter()
                .zip(&before)
                .map(|(r, b)| f((world.bodies[r.body].translation() - *b).length()))
                .fold(0.0, f64::max);
            if moved < SETTLED_MOVE {
                break;
            }
        }
        // The bucket: its mass and pitch inertia are the arm's effective ones at the tool.
        let b = &c.bucket;
        let inertia = b.effective_inertia as f32;
        let body = RigidBodyBuilder::dynamic()
            .pose(Pose::new(v3(c.home.x, c.home.y, c.home.z), v3(0.0, c.home.pitch, 0.0)))
            .gravity_scale(0.0)
            .can_sleep(false)
            .enabled_rotations(false, true, false)
            .additional_mass_properties(MassProperties::new(
                v3(0.5 * b.length, 0.0, 0.5 * b.height), // about the middle of the profile
                b.effective_mass as f32,
                Vector::splat(inertia),
            ));
        let bucket = world.insert_body(body);
        for part in &self.bucket_parts {
            world.insert_collider(
                ColliderBuilder::new(part.collider_shape())
                    .position(part.local)
                    .density(0.0)
                    .friction(b.friction as f32),
                Some(bucket),
            );
        }
        self.world = world;
        self.bucket = bucket;
        self.rocks = rocks;
        self.steps = 0;
        self.update_activity();
        self.update_stiffness()?;
        Ok(())
    }

    fn update_stiffness(&mut self) -> Result<()> {
        let b = &self.config.bucket;
        let k6 = self.arm.cartesian_stiffness(&self.q, b.joint_stiffness)?.ok_or_else(|| {
            Error::Unreachable {
                pose: format!("{:?}", self.command),
                reason: "the arm is singular there".into(),
            }
        })?;
        let idx = [0, 1, 2, 4];
        let k = Matrix4::from_fn(|r, c| k6[(idx[r], idx[c])]);
        let masses = [b.effective_mass, b.effective_mass, b.effective_mass, b.effective_inertia];
        self.stiffness = k;
        self.damping = Matrix4::from_fn(|r, c| {
            if r == c {
                2.0 * b.damping_ratio * (k[(r, r)].max(0.0) * masses[r]).sqrt()
            } else {
                0.0
            }
        });
        Ok(())
    }

    /// The config.
    pub fn config(&self) -> &RocksConfig {
        &self.config
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The seed of the current pile.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Simulated time since the last reset (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Whether the arm has halted on a jam (until the next reset).
    pub fn halted(&self) -> bool {
        self.halted
    }

    /// Joint positions of the commanded pose (rad).
    pub fn joint_positions(&self) -> &[f64] {
        &self.q
    }

    /// The commanded bucket pose.
    pub fn command(&self) -> BucketPose {
        self.command
    }

    /// How many rocks are simulated now (the rest are asleep or held fixed far from the bucket).
    pub fn active_rocks(&self) -> usize {
        self.rocks
            .iter()
            .filter(|r| {
                let b = &self.world.bodies[r.body];
                b.is_dynamic() && !b.is_sleeping()
            })
            .count()
    }

    /// The rocks of the pile.
    pub fn rocks(&self) -> &[Rock] {
        &self.rocks
    }

    /// The pose of rock `i` of [`RocksWorld::rocks`] now.
    pub fn rock_pose(&self, i: usize) -> Option<Pose> {
        self.rocks.get(i).map(|r| *self.world.bodies[r.body].position())
    }

    /// The x, y, z, pitch stiffness the impedance presents now (N/m, N, N m / rad).
    pub fn stiffness(&self) -> Matrix4<f64> {
        self.stiffness
    }

    /// The measured bucket pose.
    pub fn pose(&self) -> BucketPose {
        let body = &self.world.bodies[self.bucket];
        let t = body.translation();
        let r = body.rotation();
        // Only pitch is free: the rotation is about y.
        let pitch = 2.0 * f(r.y).atan2(f(r.w));
        let pitch =
            if pitch > std::f64::consts::PI { pitch - std::f64::consts::TAU } else { pitch };
        BucketPose { x: f(t.x), y: f(t.y), z: f(t.z), pitch }
    }

    /// A copy of the world's evolving state (see [`RocksSnapshot`]).
    pub fn snapshot(&self) -> RocksSnapshot {
        let w = &self.world;
        RocksSnapshot {
            seed: self.seed,
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            q: self.q.clone(),
            command: self.command,
            stiffness: self.stiffness,
            damping: self.damping,
            force: self.force.clone(),
            time: self.time,
            steps: self.steps,
            halted: self.halted,
        }
    }

    /// Puts the world back to `snapshot`, which must be one of this world's (same pile): what
    /// follows is bit for bit what followed the snapshot. The pipelines' workspaces are fresh.
    pub fn restore(&mut self, snapshot: &RocksSnapshot) -> Result<()> {
        if snapshot.seed != self.seed || snapshot.bodies.len() != self.world.bodies.len() {
            return Err(Error::invalid_config(
                "snapshot",
                format!("taken of pile {}, this world holds pile {}", snapshot.seed, self.seed),
            ));
        }
        let s = snapshot.clone();
        let w = &mut self.world;
        w.bodies = s.bodies;
        w.colliders = s.colliders;
        w.islands = s.islands;
        w.broad_phase = s.broad_phase;
        w.narrow_phase = s.narrow_phase;
        w.impulse_joints = s.impulse_joints;
        w.multibody_joints = s.multibody_joints;
        w.physics_pipeline = PhysicsPipeline::new();
        w.ccd_solver = CCDSolver::new();
        self.q = s.q;
        self.command = s.command;
        self.stiffness = s.stiffness;
        self.damping = s.damping;
        self.force = s.force;
        self.time = s.time;
        self.steps = s.steps;
        self.halted = s.halted;
        Ok(())
    }

    /// The sensed state: measured pose and filtered contact force (world frame, N).
    pub fn state(&self) -> BucketState {
        BucketState { pose: self.pose(), force: self.force.mean() }
    }

    fn objects(&self, with_bucket: bool) -> Vec<Object<'_>> {
        self.objects_beyond(with_bucket, f64::NEG_INFINITY)
    }

    /// The scene's objects, leaving out the rocks whose centres lie at `y < cut` (and the bin's
    /// -y wall when the cut is finite).
    fn objects_beyond(&self, with_bucket: bool, cut: f64) -> Vec<Object<'_>> {
        // bin_parts: table, +x wall, -x wall, +y wall, -y wall.
        let bin = if cut.is_finite() { &self.bin[..4] } else { &self.bin[..] };
        let mut objects = vec![Object { pose: Pose::IDENTITY, parts: bin }];
        if with_bucket {
            objects.push(Object {
                pose: *self.world.bodies[self.bucket].position(),
                parts: &self.bucket_parts,
            });
        }
        for r in &self.rocks {
            if f(self.world.bodies[r.body].translation().y) < cut {
                continue;
            }
            objects.push(Object { pose: *self.world.bodies[r.body].position(), parts: &r.parts });
        }
        objects
    }

    /// The overhead camera's image.
    pub fn image(&self) -> RgbImage {
        self.render(&self.camera)
    }

    /// The overhead camera's image and its height image (one rendering).
    pub fn images(&self) -> (RgbImage, HeightImage) {
        self.camera.render_with_heights(&RayScene::new(&self.objects(true)))
    }

    /// The height image the overhead camera would take without the bucket: where it differs
    /// from [`RocksWorld::images`]' the bucket hides the pile (for measurements, not a sensor).
    pub fn pile_height_image(&self) -> HeightImage {
        self.camera.render_with_heights(&RayScene::new(&self.objects(false))).1
    }

    /// The scene, bucket included, through any camera (e.g. a side view for figures).
    pub fn render(&self, camera: &Camera) -> RgbImage {
        camera.render(&RayScene::new(&self.objects(true)))
    }

    /// A cross-section for figures: the scene with the rocks in front of the plane `y = cut`
    /// (and the bin's -y wall) removed, so that a camera on the -y side sees the bucket in the
    /// pile.
    pub fn render_section(&self, camera: &Camera, cut: f64) -> RgbImage {
        camera.render(&RayScene::new(&self.objects_beyond(true, cut)))
    }

    /// The pile's surface (rocks and floor, not the bucket) over the bin, every `spacing` metres.
    pub fn height_map(&self, spacing: f64) -> Result<HeightMap> {
        let [lx, ly] = self.config.bin.inner;
        if !(spacing.is_finite() && spacing >= 1e-3 && spacing <= lx.min(ly)) {
            return Err(Error::invalid_config(
                "height map spacing",
                format!("{spacing} m: need 1 mm up to the bin's width"),
            ));
        }
        Ok(self.sample_height_map(spacing))
    }

    /// [`RocksWorld::height_map`] for a spacing already checked.
    fn sample_height_map(&self, spacing: f64) -> HeightMap {
        let [cx, cy] = self.config.bin.center;
        let [lx, ly] = self.config.bin.inner;
        let nx = (lx / spacing).floor() as usize + 1;
        let ny = (ly / spacing).floor() as usize + 1;
        let origin = [cx - 0.5 * (nx - 1) as f64 * spacing, cy - 0.5 * (ny - 1) as f64 * spacing];
        let scene = RayScene::new(&self.objects(false));
        HeightMap::sample(&scene, origin, spacing, nx, ny, self.config.bin.wall_height + 0.3)
    }

    /// The pile surface under a bucket path at `y`: the mean height over the bucket's width,
    /// smoothed over 4 cm along x, from a 1 cm height map of the pile now (what
    /// reference paths are laid relative to).
    pub fn path_surface(&self, y: f64) -> impl Fn(f64) -> f64 + use<> {
        // 1 cm (or the bin's width, should a bin be narrower).
        let map = self.sample_height_map(
            0.01_f64.min(self.config.bin.inner[0]).min(self.config.bin.inner[1]),
        );
        let half_width = 0.5 * self.config.bucket.width;
        move |x| map.band_mean(x, y, half_width, 0.04)
    }

    /// The recorded form of the current state: `led_here` is the motion that ended in it (its
    /// primitive and whether it jammed; `None` for a trajectory's first state), with the camera
    /// image if `capture` asks for it.
    pub fn record_step(&self, led_here: Option<&Execution>, capture: Capture) -> TrajectoryStep {
        let (image, height_image) = match capture {
            Capture::WithImage => {
                let (rgb, height) = self.images();
                (Some(rgb), Some(height))
            }
            Capture::StateOnly => (None, None),
        };
        TrajectoryStep {
            time: self.time,
            action: led_here.and_then(|e| e.action),
            jammed: led_here.is_some_and(|e| e.jammed),
            state: self.state(),
            image,
            height_image,
        }
    }

    /// One physics step with the command at `command` moving at `velocity`; returns the contact
    /// force of the step.
    fn physics_step(&mut self, command: BucketPose, velocity: [f64; 4]) -> [f64; 3] {
        let pose = self.pose();
        let body = &mut self.world.bodies[self.bucket];
        let lip = v3(pose.x, pose.y, pose.z);
        let v = body.velocity_at_point(lip);
        let w = body.angvel();
        let e = nalgebra::Vector4::new(
            command.x - pose.x,
            command.y - pose.y,
            command.z - pose.z,
            command.pitch - pose.pitch,
        );
        let ev = nalgebra::Vector4::new(
            velocity[0] - f(v.x),
            velocity[1] - f(v.y),
            velocity[2] - f(v.z),
            velocity[3] - f(w.y),
        );
        let drive = self.stiffness * e + self.damping * ev;
        body.reset_forces(false);
        body.reset_torques(false);
        let force = v3(drive[0], drive[1], drive[2]);
        body.add_force_at_point(force, lip, true);
        body.add_torque(v3(0.0, drive[3], 0.0), true);
        let before = body.linvel();
        // The configured mass, not the body's: rapier folds the additional mass in at the first step.
        let mass = self.config.bucket.effective_mass;
        self.world.step();
        let after = self.world.bodies[self.bucket].linvel();
        let dt = self.config.dt;
        let contact = [
            mass * f(after.x - before.x) / dt - drive[0],
            mass * f(after.y - before.y) / dt - drive[1],
            mass * f(after.z - before.z) / dt - drive[2],
        ];
        self.force.push(contact);
        self.time += dt;
        self.steps += 1;
        if self.steps.is_multiple_of(ACTIVITY_INTERVAL) {
            self.update_activity();
        }
        contact
    }

    /// Holds the rocks far from the bucket and at rest fixed, and frees those near it (see
    /// [`RockConfig::active_margin`](super::RockConfig::active_margin)). A fixed rock keeps its
    /// pose exactly, and is freed at rest, so this changes nothing for rocks that would not
    /// have moved.
    fn update_activity(&mut self) {
        let margin = self.config.rocks.active_margin as f32;
        let pose = *self.world.bodies[self.bucket].position();
        let mut region = self.bucket_parts[0].aabb(&pose);
        for p in &self.bucket_parts[1..] {
            region.merge(&p.aabb(&pose));
        }
        let region = region.loosened(margin);
        for r in &self.rocks {
            let body = &self.world.bodies[r.body];
            let near = r.parts.iter().any(|p| region.intersects(&p.aabb(body.position())));
            let fixed = body.body_type() == RigidBodyType::Fixed;
            if near && fixed {
                self.world.bodies[r.body].set_body_type(RigidBodyType::Dynamic, true);
            } else if !near
                && !fixed
                && body.linvel().length() < 0.02
                && body.angvel().length() < 0.2
            {
                let body = &mut self.world.bodies[r.body];
                body.set_linvel(Vector::ZERO, false);
                body.set_angvel(Vector::ZERO, false);
                body.set_body_type(RigidBodyType::Fixed, false);
            }
        }
    }

    /// Follows `path(t)` (offset from `start`, and its rate) for `duration` seconds, halting on a
    /// jam.
    fn run(
        &mut self,
        action: Option<Primitive>,
        start: BucketPose,
        duration: f64,
        keep: Stream,
        path: impl Fn(f64) -> [f64; 4],
    ) -> Execution {
        let before = self.state();
        let n = ((duration / self.config.dt).round() as usize).max(1);
        let mut stream = Vec::new();
        let mut peak = before.force_norm();
        let mut jammed = false;
        let mut last = path(0.0);
        let mut steps = 0;
        for i in 1..=n {
            let t = duration * i as f64 / n as f64;
            let off = path(t);
            let rate: [f64; 4] = std::array::from_fn(|k| (off[k] - last[k]) * n as f64 / duration);
            last = off;
            let command = start.offset(off);
            self.physics_step(command, rate);
            steps += 1;
            let state = self.state();
            peak = peak.max(state.force_norm());
            if keep == Stream::Keep {
                stream.push(StreamSample { time: self.time, command, state });
            }
            if state.force_norm() > self.config.bucket.jam_force {
                jammed = true;
                break;
            }
        }
        if jammed {
            // The reflex stops the arm where it is.
            self.halted = true;
            self.command = self.pose();
        }
        Execution {
            action,
            before,
            after: self.state(),
            jammed,
            peak_force: peak,
            duration: steps as f64 * duration / n as f64,
            stream,
        }
    }

    fn reach(&mut self, pose: &BucketPose) -> Result<Vec<f64>> {
        Ok(self.arm.ik(&bucket_isometry(pose), &self.q)?.0)
    }

    /// Executes primitive `p` from the current command: checks its poses are reachable (an
    /// unreachable one is [`Error::Unreachable`] and nothing moves), then advances physics for
    /// its duration. `stream` says whether to keep every physics step in [`Execution::stream`]. After a jam the
    /// arm stays halted and every further motion is [`Error::Halted`] until [`reset`](Self::reset).
    pub fn execute(&mut self, p: Primitive, stream: Stream) -> Result<Execution> {
        if self.halted {
            return Err(Error::Halted);
        }
        let params = self.config.primitives;
        let start = match self.config.bucket.anchor {
            CommandAnchor::Measured => self.pose(),
            CommandAnchor::Commanded => self.command,
        };
        let end = start.offset(params.displacement(p));
        if p == Primitive::Wiggle {
            let a = params.wiggle_amplitude;
            self.reach(&start.offset([a, 0.0, 0.0, 0.0]))?;
            self.reach(&start.offset([-a, 0.0, 0.0, 0.0]))?;
        }
        let q_end = self.reach(&end)?;
        let e = self.run(Some(p), start, params.duration(p), stream, |t| params.offset_at(p, t));
        if !e.jammed {
            self.command = end;
            self.q = q_end;
            self.update_stiffness()?;
        }
        Ok(e)
    }

    /// Moves the command in a straight line to `target` at `speed` m/s (pitch in proportion; at
    /// least 0.1 s), open loop, halting on a jam like a primitive.
    pub fn move_to(&mut self, target: BucketPose, speed: f64, stream: Stream) -> Result<Execution> {
        if self.halted {
            return Err(Error::Halted);
        }
        if !(speed.is_finite() && speed > 0.0) || target.to_array().iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid_config("move_to", "target must be finite and speed > 0"));
        }
        let q_end = self.reach(&target)?;
        let start = self.command;
        let (a, b) = (start.to_array(), target.to_array());
        let delta: [f64; 4] = std::array::from_fn(|k| b[k] - a[k]);
        let dist = (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt();
        let duration = (dist / speed).max(delta[3].abs() / 1.0).max(0.1);
        let e = self.run(None, start, duration, stream, |t| delta.map(|d| d * t / duration));
        if !e.jammed {
            self.command = target;
            self.q = q_end;
            self.update_stiffness()?;
        }
        Ok(e)
    }

    /// Holds the command for `duration` seconds (contact can still jam); a duration that is not
    /// finite, negative or above [`MAX_HOLD_S`] is an error and nothing moves.
    pub fn hold(&mut self, duration: f64, stream: Stream) -> Result<Execution> {
        if self.halted {
            return Err(Error::Halted);
        }
        if !(duration.is_finite() && (0.0..=MAX_HOLD_S).contains(&duration)) {
            return Err(Error::invalid_config(
                "hold",
                format!("{duration} s: need 0 to {MAX_HOLD_S} s"),
            ));
        }
        let start = self.command;
        Ok(self.run(None, start, duration.max(self.config.dt), stream, |_| [0.0; 4]))
    }

    /// The open-loop lift after the close phase, then the weighing: the rocks whose centres
    /// lie inside the bucket. A lift that jams (or a world already halted) weighs 0, as the
    /// paper counts jammed trials.
    pub fn lift_and_weigh(&mut self) -> Result<Lift> {
        if self.halted {
            return Ok(Lift { mass: 0.0, rocks: 0, jammed: true });
        }
        let l = self.config.lift;
        let top = self.command.offset([0.0, 0.0, l.height, 0.0]);
        let e = self.move_to(top, l.speed, Stream::Discard)?;
        if e.jammed {
            return Ok(Lift { mass: 0.0, rocks: 0, jammed: true });
        }
        if self.hold(l.hold, Stream::Discard)?.jammed {
            return Ok(Lift { mass: 0.0, rocks: 0, jammed: true });
        }
        let (rocks, mass) = self.held_rocks();
        Ok(Lift { mass, rocks, jammed: false })
    }

    /// The rocks whose centres of mass are inside the bucket (count, total mass in kg).
    pub fn held_rocks(&self) -> (usize, f64) {
        let b = &self.config.bucket;
        let pose = *self.world.bodies[self.bucket].position();
        let mut count = 0;
        let mut mass = 0.0;
        for r in &self.rocks {
            let local = pose.inverse_transform_point(self.world.bodies[r.body].center_of_mass());
            let (x, y, z) = (f(local.x), f(local.y), f(local.z));
            if inside_bucket(b, x, y, z, 0.5 * self.config.rocks.size[1]) {
                count += 1;
                mass += r.mass;
            }
        }
        (count, mass)
    }

    /// An FNV-1a digest of every body's pose and the time: equal digests mean bit-identical
    /// worlds.
    pub fn digest(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bits: u64| {
            for byte in bits.to_le_bytes() {
                h ^= u64::from(byte);
                h = h.wrapping_mul(0x100_0000_01b3);
            }
        };
        eat(self.time.to_bits());
        let bodies = std::iter::once(self.bucket).chain(self.rocks.iter().map(|r| r.body));
        for handle in bodies {
            let p = self.world.bodies[handle].position();
            for v in p.translation.to_array().into_iter().chain(p.rotation.to_array()) {
                eat(u64::from(v.to_bits()));
            }
        }
        h
    }
}
