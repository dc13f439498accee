//! Rock-digging trajectories as MCAP: per step the bucket pose (`foxglove.PoseInFrame`), the
//! overhead image (`foxglove.RawImage`, rgb8) and its height image (`16UC1`, mm), the contact force, and the step record that the
//! reader rebuilds trajectories from (action, jam flag, pose, force); per trajectory its outcome
//! (jammed, excavated mass). The config is stored as metadata. Log times run on across
//! trajectories (each starts one second after the previous one ended), so Foxglove plays a
//! whole dataset as one timeline and every image is matched to its step by its log time.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde::{Deserialize, Serialize};

use super::camera::{HeightImage, RgbImage};
use super::config::RocksConfig;
use super::primitive::{BucketState, Primitive};
use crate::mcap_log::{self, JsonMcapWriter, LogReader, Salvaged, TopicId};
use crate::{Error, Result};

/// Topic of the step records.
pub const STEP_TOPIC: &str = "/rocks/step";
/// Topic of the bucket poses (`foxglove.PoseInFrame`).
pub const POSE_TOPIC: &str = "/rocks/bucket_pose";
/// Topic of the contact forces.
pub const FORCE_TOPIC: &str = "/rocks/contact_force";
/// Topic of the camera images (`foxglove.RawImage`).
pub const IMAGE_TOPIC: &str = "/rocks/camera";
/// Topic of the height images (`foxglove.RawImage`, `16UC1` millimetres).
pub const HEIGHT_TOPIC: &str = "/rocks/height";
/// Topic of the trajectory outcomes.
pub const OUTCOME_TOPIC: &str = "/rocks/outcome";
/// Metadata record holding the world config as JSON.
pub const CONFIG_METADATA: &str = "excavo.rocks.config";

/// One recorded state: the first of a trajectory, or the one a primitive led to.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryStep {
    /// World time (s).
    pub time: f64,
    /// The action that led here (`None` for the first state).
    pub action: Option<Primitive>,
    /// That action ended in a halt.
    pub jammed: bool,
    /// Pose and contact force.
    pub state: BucketState,
    /// The overhead image, if recorded.
    pub image: Option<RgbImage>,
    /// Its height image, if recorded.
    pub height_image: Option<HeightImage>,
}

/// One trajectory: its states in order and its outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// Index in the dataset.
    pub id: u32,
    /// Seed of the pile.
    pub seed: u64,
    /// What chose the actions (e.g. `random`, `follow`).
    pub policy: String,
    /// The states.
    pub steps: Vec<TrajectoryStep>,
    /// Whether it ended in a jam.
    pub jammed: bool,
    /// Excavated mass after the lift (kg; 0 if jammed or not lifted).
    pub mass: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StepMessage {
    trajectory: u32,
    index: u32,
    time: f64,
    action: Option<Primitive>,
    jammed: bool,
    pose: [f64; 4],
    force: [f64; 3],
    has_image: bool,
    /// Logs written before height images have no key.
    #[serde(default)]
    has_height: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutcomeMessage {
    trajectory: u32,
    seed: u64,
    policy: String,
    steps: u32,
    jammed: bool,
    mass_kg: f64,
}

#[derive(Serialize, Deserialize)]
struct Timestamp {
    sec: u64,
    nsec: u32,
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp { sec: ns / 1_000_000_000, nsec: (ns % 1_000_000_000) as u32 }
}

#[derive(Serialize, Deserialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct FoxglovePose {
    position: Xyz,
    orientation: Quaternion,
}

#[derive(Serialize)]
struct PoseInFrame {
    timestamp: Timestamp,
    frame_id: &'static str,
    pose: FoxglovePose,
}

#[derive(Serialize)]
struct ForceMessage {
    timestamp: Timestamp,
    frame_id: &'static str,
    force: Xyz,
}

#[derive(Serialize, Deserialize)]
struct RawImage {
    timestamp: Timestamp,
    frame_id: String,
    width: u32,
    height: u32,
    encoding: String,
    step: u32,
    data: String,
}

impl RawImage {
    /// A camera frame at log time `time` (ns): `bytes` row-major, `encoding` one of ours
    /// (`rgb8`, `16UC1`), the row stride from the bytes per row.
    fn camera(time: u64, width: usize, height: usize, encoding: &str, bytes: &[u8]) -> Self {
        Self {
            timestamp: timestamp(time),
            frame_id: "camera".into(),
            width: width as u32,
            height: height as u32,
            encoding: encoding.into(),
            step: (bytes.len() / height.max(1)) as u32,
            data: BASE64.encode(bytes),
        }
    }
}

const TIME_SCHEMA: &str = r#"{"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}}"#;
const XYZ_SCHEMA: &str = r#"{"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}}"#;

fn pose_schema() -> String {
    format!(
        r#"{{"title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame in 3D space", "type": "object", "properties": {{"timestamp": {TIME_SCHEMA}, "frame_id": {{"type": "string"}}, "pose": {{"type": "object", "properties": {{"position": {XYZ_SCHEMA}, "orientation": {{"type": "object", "properties": {{"x": {{"type": "number"}}, "y": {{"type": "number"}}, "z": {{"type": "number"}}, "w": {{"type": "number"}}}}}}}}}}}}}}"#
    )
}

fn image_schema() -> String {
    format!(
        r#"{{"title": "foxglove.RawImage", "description": "A raw image", "type": "object", "properties": {{"timestamp": {TIME_SCHEMA}, "frame_id": {{"type": "string"}}, "width": {{"type": "integer", "minimum": 0}}, "height": {{"type": "integer", "minimum": 0}}, "encoding": {{"type": "string"}}, "step": {{"type": "integer", "minimum": 0}}, "data": {{"type": "string", "contentEncoding": "base64"}}}}}}"#
    )
}

fn force_schema() -> String {
    format!(
        r#"{{"title": "excavo.rocks.ContactForce", "description": "Contact force on the bucket, world frame (N)", "type": "object", "properties": {{"timestamp": {TIME_SCHEMA}, "frame_id": {{"type": "string"}}, "force": {XYZ_SCHEMA}}}}}"#
    )
}

const STEP_SCHEMA: &str = r#"{"title": "excavo.rocks.Step", "description": "One state of a trajectory: the primitive that led to it (null first), whether it jammed, pose [x, y, z, pitch] and contact force [Fx, Fy, Fz]", "type": "object", "properties": {"trajectory": {"type": "integer"}, "index": {"type": "integer"}, "time": {"type": "number"}, "action": {"type": ["string", "null"]}, "jammed": {"type": "boolean"}, "pose": {"type": "array", "items": {"type": "number"}}, "force": {"type": "array", "items": {"type": "number"}}, "has_image": {"type": "boolean"}, "has_height": {"type": "boolean"}}, "required": ["trajectory", "index", "time", "action", "jammed", "pose", "force", "has_image"]}"#;

const OUTCOME_SCHEMA: &str = r#"{"title": "excavo.rocks.Outcome", "description": "How a trajectory ended: jammed, and the excavated mass after the lift (kg)", "type": "object", "properties": {"trajectory": {"type": "integer"}, "seed": {"type": "integer"}, "policy": {"type": "string"}, "steps": {"type": "integer"}, "jammed": {"type": "boolean"}, "mass_kg": {"type": "number"}}, "required": ["trajectory", "seed", "policy", "steps", "jammed", "mass_kg"]}"#;

fn ns(time_s: f64) -> u64 {
    (time_s * 1e9).round().max(0.0) as u64
}

/// Writes trajectories into one MCAP file, atomically (see [`JsonMcapWriter`]).
pub struct RocksLogWriter {
    writer: JsonMcapWriter,
    topics: [TopicId; 6],
    clock: f64,
}

impl RocksLogWriter {
    /// Starts a log at `path` for a world built from `config`.
    pub fn create(path: &Path, config: &RocksConfig) -> Result<Self> {
        let mut writer = JsonMcapWriter::create(path)?;
        let topics = [
            writer.add_topic(STEP_TOPIC, "excavo.rocks.Step", STEP_SCHEMA)?,
            writer.add_topic(POSE_TOPIC, "foxglove.PoseInFrame", &pose_schema())?,
            writer.add_topic(FORCE_TOPIC, "excavo.rocks.ContactForce", &force_schema())?,
            writer.add_topic(IMAGE_TOPIC, "foxglove.RawImage", &image_schema())?,
            writer.add_topic(HEIGHT_TOPIC, "foxglove.RawImage", &image_schema())?,
            writer.add_topic(OUTCOME_TOPIC, "excavo.rocks.Outcome", OUTCOME_SCHEMA)?,
        ];
        writer.write_json_metadata(CONFIG_METADATA, config)?;
        Ok(Self { writer, topics, clock: 0.0 })
    }

    /// Appends one whole trajectory.
    pub fn write_trajectory(&mut self, t: &Trajectory) -> Result<()> {
        self.write_trajectory_with(t, &[])
    }

    /// Adds a topic of the caller's (e.g. a planner's decisions) for
    /// [`RocksLogWriter::write_trajectory_with`]; its messages follow `json_schema`.
    pub fn add_topic(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<TopicId> {
        self.writer.add_topic(topic, schema_name, json_schema)
    }

    /// Appends one whole trajectory and, for each `(topic, step, message)` of `extra`, the
    /// message at the log time of step `step` (an index into `t.steps`; past the end: the last).
    pub fn write_trajectory_with(
        &mut self,
        t: &Trajectory,
        extra: &[(TopicId, usize, serde_json::Value)],
    ) -> Result<()> {
        let [step_topic, pose_topic, force_topic, image_topic, height_topic, outcome_topic] =
            self.topics;
        let start = t.steps.first().map_or(0.0, |s| s.time);
        let offset = self.clock - start;
        let mut last = self.clock;
        for (index, s) in t.steps.iter().enumerate() {
            let time = ns(s.time + offset);
            last = s.time + offset;
            let p = s.state.pose;
            let message = StepMessage {
                trajectory: t.id,
                index: index as u32,
                time: s.time,
                action: s.action,
                jammed: s.jammed,
                pose: p.to_array(),
                force: s.state.force,
                has_image: s.image.is_some(),
                has_height: s.height_image.is_some(),
            };
            self.writer.write(step_topic, time, &message)?;
            let half = 0.5 * p.pitch;
            let pose = PoseInFrame {
                timestamp: timestamp(time),
                frame_id: "world",
                pose: FoxglovePose {
                    position: Xyz { x: p.x, y: p.y, z: p.z },
                    orientation: Quaternion { x: 0.0, y: half.sin(), z: 0.0, w: half.cos() },
                },
            };
            self.writer.write(pose_topic, time, &pose)?;
            let [fx, fy, fz] = s.state.force;
            let force = ForceMessage {
                timestamp: timestamp(time),
                frame_id: "world",
                force: Xyz { x: fx, y: fy, z: fz },
            };
            self.writer.write(force_topic, time, &force)?;
            if let Some(image) = &s.image {
                let raw = RawImage::camera(time, image.width, image.height, "rgb8", &image.data);
                self.writer.write(image_topic, time, &raw)?;
            }
            if let Some(image) = &s.height_image {
                let bytes: Vec<u8> = image.data.iter().flat_map(|h| h.to_le_bytes()).collect();
                let raw = RawImage::camera(time, image.width, image.height, "16UC1", &bytes);
                self.writer.write(height_topic, time, &raw)?;
            }
            for (topic, _, message) in extra.iter().filter(|e| e.1.min(t.steps.len() - 1) == index)
            {
                self.writer.write(*topic, time, message)?;
            }
        }
        let outcome = OutcomeMessage {
            trajectory: t.id,
            seed: t.seed,
            policy: t.policy.clone(),
            steps: t.steps.len() as u32,
            jammed: t.jammed,
            mass_kg: t.mass,
        };
        self.writer.write(outcome_topic, ns(last), &outcome)?;
        self.clock = last + 1.0;
        Ok(())
    }

    /// Finishes the file and moves it into place.
    pub fn finish(self) -> Result<()> {
        self.writer.finish()
    }
}

/// The trajectories read back from a log.
#[derive(Debug)]
pub struct RocksLog {
    /// The world config stored with the log (`None` if its record is missing or damaged).
    pub config: Option<RocksConfig>,
    /// Every complete trajectory (its outcome was written) before any damage, in order.
    pub trajectories: Vec<Trajectory>,
}

/// Reads a log back into trajectories, keeping every complete one before any damage (a
/// trajectory is complete when its outcome and every announced image lie before it).
pub fn read_log(bytes: &[u8]) -> Result<Salvaged<RocksLog>> {
    let mut reader = LogReader::new(bytes)?;
    let steps = reader.topic::<StepMessage>(STEP_TOPIC)?;
    let outcomes = reader.topic::<OutcomeMessage>(OUTCOME_TOPIC)?;
    let images = reader.topic::<RawImage>(IMAGE_TOPIC)?;
    let heights = reader.topic::<RawImage>(HEIGHT_TOPIC)?;
    let config = reader.metadata::<RocksConfig>(CONFIG_METADATA);
    // Images that do not decode are damage at their message, like any bad message.
    let mut bad_image: Option<(u64, u64, String)> = None;
    let mut note_bad = |position: u64, reason: String| {
        if bad_image.as_ref().is_none_or(|(p, _, _)| position < *p) {
            bad_image = Some((position, reader.offset_of(position), reason));
        }
    };
    let mut frames = Frames::default();
    for (index, (time, position, raw)) in images.into_iter().enumerate() {
        match decode_raw(&raw, "rgb8", 3) {
            Ok(data) => {
                let image =
                    RgbImage { width: raw.width as usize, height: raw.height as usize, data };
                frames.rgb.insert(time, image);
            }
            Err(reason) => {
                note_bad(position, format!("image {index} on `{IMAGE_TOPIC}`: {reason}"));
                break;
            }
        }
    }
    for (index, (time, position, raw)) in heights.into_iter().enumerate() {
        match decode_raw(&raw, "16UC1", 2) {
            Ok(bytes) => {
                let data =
                    bytes.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
                let image =
                    HeightImage { width: raw.width as usize, height: raw.height as usize, data };
                frames.height.insert(time, image);
            }
            Err(reason) => {
                note_bad(position, format!("image {index} on `{HEIGHT_TOPIC}`: {reason}"));
                break;
            }
        }
    }
    let mut salvaged = reader.finish(|keep| {
        let cut = bad_image.as_ref().map_or(u64::MAX, |(position, _, _)| *position);
        let keep = |position: u64| keep(position) && position < cut;
        assemble(steps, outcomes, frames, &keep, config)
    });
    if let Some((_, offset, reason)) = bad_image {
        let damage = Error::DamagedLog { offset, reason };
        salvaged.damage = mcap_log::first_damage(salvaged.damage.take(), Some(damage));
    }
    Ok(salvaged)
}

/// The decoded images of a log by log time.
#[derive(Default)]
struct Frames {
    rgb: HashMap<u64, RgbImage>,
    height: HashMap<u64, HeightImage>,
}

/// The pixel bytes of `raw`, which must be `encoding` with `bytes_per_pixel` bytes a pixel.
fn decode_raw(
    raw: &RawImage,
    encoding: &str,
    bytes_per_pixel: usize,
) -> std::result::Result<Vec<u8>, String> {
    let data = BASE64.decode(raw.data.as_bytes()).map_err(|e| format!("not base64: {e}"))?;
    let (w, h) = (raw.width as usize, raw.height as usize);
    let expected = w.checked_mul(h).and_then(|n| n.checked_mul(bytes_per_pixel));
    if raw.encoding != encoding || expected != Some(data.len()) {
        return Err(format!(
            "expected {encoding} {w}x{h}, got {} with {} bytes",
            raw.encoding,
            data.len()
        ));
    }
    Ok(data)
}

/// The complete trajectories among the messages `keep` lets through.
fn assemble(
    steps: mcap_log::Messages<StepMessage>,
    outcomes: mcap_log::Messages<OutcomeMessage>,
    mut frames: Frames,
    keep: &dyn Fn(u64) -> bool,
    config: Option<RocksConfig>,
) -> RocksLog {
    // Per trajectory: its steps, and whether an image it announced is missing (lost to damage).
    let mut pending: BTreeMap<u32, (Vec<TrajectoryStep>, bool)> = BTreeMap::new();
    for (time, position, m) in steps {
        if !keep(position) {
            continue;
        }
        let image = if m.has_image { frames.rgb.remove(&time) } else { None };
        let height_image = if m.has_height { frames.height.remove(&time) } else { None };
        let missing = (m.has_image && image.is_none()) || (m.has_height && height_image.is_none());
        let step = TrajectoryStep {
            time: m.time,
            action: m.action,
            jammed: m.jammed,
            state: BucketState {
                pose: super::primitive::BucketPose::from_array(m.pose),
                force: m.force,
            },
            image,
            height_image,
        };
        let entry = pending.entry(m.trajectory).or_default();
        entry.0.push(step);
        entry.1 |= missing;
    }
    let mut trajectories = Vec::new();
    for (_, position, o) in outcomes {
        if !keep(position) {
            continue;
        }
        let Some((steps, missing)) = pending.remove(&o.trajectory) else { continue };
        if missing || steps.len() != o.steps as usize {
            continue;
        }
        trajectories.push(Trajectory {
            id: o.trajectory,
            seed: o.seed,
            policy: o.policy,
            steps,
            jammed: o.jammed,
            mass: o.mass_kg,
        });
    }
    RocksLog { config, trajectories }
}

/// Reads a log file; see [`read_log`].
pub fn read_log_file(path: &Path) -> Result<Salvaged<RocksLog>> {
    read_log(&mcap_log::read_file(path)?)
}
