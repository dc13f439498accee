//! RASSOR logs: every step (command and readings) and periodic terrain snapshots as MCAP, with
//! the simulator's config as metadata, for the 2D and the 3D simulator alike.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::sim2d::{Action2d, Config2d, Readings2d};
use super::sim3d::{Command3d, Config3d, Readings3d};
use super::terrain2d::LineTerrain;
use super::terrain3d::HeightTerrain;
use crate::Result;
use crate::mcap_log::{self, JsonMcapWriter, LogReader, Salvaged, TopicId};

/// The topic of the per-step samples.
pub const STATE_TOPIC_2D: &str = "/rassor2d/state";
/// The topic of terrain profile snapshots.
pub const TERRAIN_TOPIC_2D: &str = "/rassor2d/terrain";
/// The metadata record holding the config (JSON) and the terrain seed.
pub const CONFIG_METADATA_2D: &str = "excavo.rassor2d.config";

/// One step: the action applied and the readings after it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sample2d {
    /// Time at the end of the step (s).
    pub time_s: f64,
    /// The action.
    pub action: Action2d,
    /// The readings.
    pub readings: Readings2d,
}

/// The surface heights at one time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainProfile {
    /// Time (s).
    pub time_s: f64,
    /// Grid spacing (m); heights are at `x = i * dx`.
    pub dx: f64,
    /// Heights (m).
    pub heights: Vec<f64>,
}

const NUMBERS: &str = r#"{"type": "array", "items": {"type": "number"}}"#;

fn sample_schema() -> String {
    format!(
        r#"{{
  "title": "excavo.rassor2d.Sample",
  "description": "One step of the 2D RASSOR simulator: the action and the readings after it (pairs are front, rear).",
  "type": "object",
  "properties": {{
    "time_s": {{"type": "number"}},
    "action": {{"type": "string", "enum": ["Idle", "Forward", "Backward", "RaiseFront", "LowerFront", "RaiseRear", "LowerRear"]}},
    "readings": {{"type": "object", "properties": {{
      "x": {{"type": "number"}}, "arms": {n}, "pitch": {{"type": "number"}}, "drum_heights": {n},
      "chassis_height": {{"type": "number"}}, "removed": {n}, "fill": {n}, "drum_currents": {n},
      "arm_currents": {n}, "wheel_power": {{"type": "number"}}, "power": {{"type": "number"}},
      "used_ah": {{"type": "number"}}, "out_of_bounds": {{"type": "boolean"}}, "stuck": {{"type": "boolean"}},
      "limit": {{"type": "boolean"}}, "full": {{"type": "boolean"}}}}}}
  }},
  "required": ["time_s", "action", "readings"]
}}"#,
        n = NUMBERS
    )
}

fn terrain_schema() -> String {
    format!(
        r#"{{"title": "excavo.rassor2d.TerrainProfile", "type": "object", "properties": {{"time_s": {{"type": "number"}}, "dx": {{"type": "number"}}, "heights": {NUMBERS}}}, "required": ["time_s", "dx", "heights"]}}"#
    )
}

/// The simulator description stored beside the samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRecord2d {
    /// The config.
    pub config: Config2d,
    /// The terrain seed.
    pub seed: u64,
}

/// A log's state and terrain channels, shared by both simulators' writers.
struct Channels {
    writer: JsonMcapWriter,
    state: TopicId,
    terrain: TopicId,
}

impl Channels {
    fn create<M: Serialize>(
        path: &Path,
        (state_topic, state_schema): (&str, &str),
        (terrain_topic, terrain_schema): (&str, &str),
        (metadata_name, metadata): (&str, &M),
    ) -> Result<Self> {
        let mut writer = JsonMcapWriter::create(path)?;
        let schema_name = |topic: &str| format!("excavo{}", topic.replace('/', "."));
        let state = writer.add_topic(state_topic, &schema_name(state_topic), state_schema)?;
        let terrain =
            writer.add_topic(terrain_topic, &schema_name(terrain_topic), terrain_schema)?;
        writer.write_json_metadata(metadata_name, metadata)?;
        Ok(Self { writer, state, terrain })
    }
}

/// Streams a 2D run into an MCAP file (atomically; see [`JsonMcapWriter`]).
pub struct Rassor2dLogWriter(Channels);

fn ns(time_s: f64) -> u64 {
    (time_s * 1e9).round().max(0.0) as u64
}

impl Rassor2dLogWriter {
    /// Starts a log at `path` describing the run.
    pub fn create(path: &Path, sim: &SimRecord2d) -> Result<Self> {
        Channels::create(
            path,
            (STATE_TOPIC_2D, &sample_schema()),
            (TERRAIN_TOPIC_2D, &terrain_schema()),
            (CONFIG_METADATA_2D, sim),
        )
        .map(Self)
    }

    /// Appends one step.
    pub fn write_step(&mut self, sample: &Sample2d) -> Result<()> {
        self.0.writer.write(self.0.state, ns(sample.time_s), sample)
    }

    /// Appends the terrain profile at `time_s`.
    pub fn write_terrain(&mut self, time_s: f64, terrain: &LineTerrain) -> Result<()> {
        let profile =
            TerrainProfile { time_s, dx: terrain.dx(), heights: terrain.heights().to_vec() };
        self.0.writer.write(self.0.terrain, ns(time_s), &profile)
    }

    /// Finishes the file and moves it into place.
    pub fn finish(self) -> Result<()> {
        self.0.writer.finish()
    }
}

/// The topic of the 3D per-step samples.
pub const STATE_TOPIC_3D: &str = "/rassor3d/state";
/// The topic of 3D heightfield snapshots.
pub const TERRAIN_TOPIC_3D: &str = "/rassor3d/terrain";
/// The metadata record holding the 3D config (JSON) and the terrain seed.
pub const CONFIG_METADATA_3D: &str = "excavo.rassor3d.config";

/// One 3D physics step: the setpoints and the readings after it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sample3d {
    /// The motor setpoints.
    pub command: Command3d,
    /// The readings (their `time_s` stamps the message).
    pub readings: Readings3d,
}

/// The heightfield at one time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainGrid {
    /// Time (s).
    pub time_s: f64,
    /// Vertex spacing (m).
    pub cell: f64,
    /// Vertices along x.
    pub nx: usize,
    /// Vertices along z.
    pub nz: usize,
    /// Heights, row-major by z (m).
    pub heights: Vec<f64>,
}

/// The 3D simulator description stored beside the samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRecord3d {
    /// The config.
    pub config: Config3d,
    /// The terrain seed.
    pub seed: u64,
}

const OBJECT: &str = r#"{"type": "object"}"#;

fn schema_3d(title: &str, description: &str, fields: &[(&str, &str)]) -> String {
    let props: Vec<String> = fields.iter().map(|(k, v)| format!(r#""{k}": {v}"#)).collect();
    format!(
        r#"{{"title": "{title}", "description": "{description}", "type": "object", "properties": {{{}}}}}"#,
        props.join(", ")
    )
}

/// Streams a 3D run into an MCAP file (atomically; see [`JsonMcapWriter`]).
pub struct Rassor3dLogWriter(Channels);

impl Rassor3dLogWriter {
    /// Starts a log at `path` describing the run.
    pub fn create(path: &Path, sim: &SimRecord3d) -> Result<Self> {
        let state = schema_3d(
            "excavo.rassor3d.Sample",
            "One 3D physics step: motor setpoints and readings (pose, IMU, drum heights, currents, power).",
            &[("command", OBJECT), ("readings", OBJECT)],
        );
        let number = r#"{"type": "number"}"#;
        let integer = r#"{"type": "integer"}"#;
        let terrain = schema_3d(
            "excavo.rassor3d.TerrainGrid",
            "The heightfield, row-major by z.",
            &[
                ("time_s", number),
                ("cell", number),
                ("nx", integer),
                ("nz", integer),
                ("heights", NUMBERS),
            ],
        );
        Channels::create(
            path,
            (STATE_TOPIC_3D, &state),
            (TERRAIN_TOPIC_3D, &terrain),
            (CONFIG_METADATA_3D, sim),
        )
        .map(Self)
    }

    /// Appends one step.
    pub fn write_step(&mut self, sample: &Sample3d) -> Result<()> {
        self.0.writer.write(self.0.state, ns(sample.readings.time_s), sample)
    }

    /// Appends the heightfield at `time_s`.
    pub fn write_terrain(&mut self, time_s: f64, terrain: &HeightTerrain) -> Result<()> {
        let (nx, nz) = terrain.dims();
        let grid = TerrainGrid {
            time_s,
            cell: terrain.cell(),
            nx,
            nz,
            heights: terrain.heights().to_vec(),
        };
        self.0.writer.write(self.0.terrain, ns(time_s), &grid)
    }

    /// Finishes the file and moves it into place.
    pub fn finish(self) -> Result<()> {
        self.0.writer.finish()
    }
}

/// A 3D log read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Rassor3dLog {
    /// The simulator it was recorded from (`None` if its record is missing or damaged).
    pub sim: Option<SimRecord3d>,
    /// The steps, in order.
    pub samples: Vec<Sample3d>,
    /// The heightfield snapshots, in order.
    pub terrain: Vec<TerrainGrid>,
}

/// Reads a 3D log, returning everything before any damage, and the damage.
pub fn read_log_3d(bytes: &[u8]) -> Result<Salvaged<Rassor3dLog>> {
    let read =
        read_states_and_terrain(bytes, STATE_TOPIC_3D, TERRAIN_TOPIC_3D, CONFIG_METADATA_3D)?;
    Ok(read.map(|(sim, samples, terrain)| Rassor3dLog { sim, samples, terrain }))
}

/// The metadata record, state and terrain messages of a RASSOR log, with one cutoff.
type StatesAndTerrain<M, S, T> = (Option<M>, Vec<S>, Vec<T>);

fn read_states_and_terrain<M: DeserializeOwned, S: DeserializeOwned, T: DeserializeOwned>(
    bytes: &[u8],
    state_topic: &str,
    terrain_topic: &str,
    metadata: &str,
) -> Result<Salvaged<StatesAndTerrain<M, S, T>>> {
    let mut reader = LogReader::new(bytes)?;
    let samples = reader.topic::<S>(state_topic)?;
    let terrain = reader.topic::<T>(terrain_topic)?;
    let sim = reader.metadata::<M>(metadata);
    Ok(reader
        .finish(|keep| (sim, mcap_log::before(samples, keep), mcap_log::before(terrain, keep))))
}

/// A 2D log read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Rassor2dLog {
    /// The simulator it was recorded from (`None` if its record is missing or damaged).
    pub sim: Option<SimRecord2d>,
    /// The steps, in order.
    pub samples: Vec<Sample2d>,
    /// The terrain profiles, in order.
    pub terrain: Vec<TerrainProfile>,
}

/// Reads a 2D log, returning everything before any damage, and the damage.
pub fn read_log_2d(bytes: &[u8]) -> Result<Salvaged<Rassor2dLog>> {
    let read =
        read_states_and_terrain(bytes, STATE_TOPIC_2D, TERRAIN_TOPIC_2D, CONFIG_METADATA_2D)?;
    Ok(read.map(|(sim, samples, terrain)| Rassor2dLog { sim, samples, terrain }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regolith::Rassor2d;

    #[test]
    fn round_trip_and_damage() {
        let dir = std::env::temp_dir().join(format!("excavo-rassor2d-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let config = Config2d::default();
        let mut sim = Rassor2d::new(config.clone(), 4).unwrap();
        let mut writer =
            Rassor2dLogWriter::create(&path, &SimRecord2d { config, seed: 4 }).unwrap();
        let mut written = Vec::new();
        for k in 0..300 {
            let action = Action2d::ALL[k % 7];
            let readings = sim.step(action);
            let sample = Sample2d { time_s: 0.1 * (k + 1) as f64, action, readings };
            writer.write_step(&sample).unwrap();
            written.push(sample);
            if k % 100 == 99 {
                writer.write_terrain(sample.time_s, sim.terrain()).unwrap();
            }
        }
        writer.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let crate::mcap_log::Salvaged { value: log, damage } = read_log_2d(&bytes).unwrap();
        assert!(damage.is_none());
        assert_eq!(log.samples, written);
        assert_eq!(log.terrain.len(), 3);
        assert_eq!(log.terrain[2].heights, sim.terrain().heights());
        let crate::mcap_log::Salvaged { value: cut, damage } =
            read_log_2d(&bytes[..bytes.len() * 2 / 3]).unwrap();
        assert!(damage.is_some(), "a truncated log says so");
        assert!(cut.samples.len() <= written.len());
        assert_eq!(cut.samples[..], written[..cut.samples.len()]);
    }

    #[test]
    fn round_trip_3d() {
        use crate::regolith::Rassor3d;
        let dir = std::env::temp_dir().join(format!("excavo-rassor3d-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let config = Config3d::default();
        let mut sim = Rassor3d::new(config.clone(), 2).unwrap();
        let mut writer =
            Rassor3dLogWriter::create(&path, &SimRecord3d { config, seed: 2 }).unwrap();
        let command = Command3d { wheel_speed: 0.5, arm_targets: [0.5, 0.5], drum_speed: 3.0 };
        let mut written = Vec::new();
        for _ in 0..60 {
            let sample = Sample3d { command, readings: sim.step(&command) };
            writer.write_step(&sample).unwrap();
            written.push(sample);
        }
        writer.write_terrain(1.0, sim.terrain()).unwrap();
        writer.finish().unwrap();
        let crate::mcap_log::Salvaged { value: log, damage } =
            read_log_3d(&std::fs::read(&path).unwrap()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(damage.is_none());
        assert_eq!(log.samples, written);
        assert_eq!(log.terrain[0].heights, sim.terrain().heights());
    }
}
