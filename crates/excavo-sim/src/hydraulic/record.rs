//! M545 logs: the samples of a data collection as MCAP, with the machine config as metadata.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::{M545Config, OperatingConditions};
use super::machine::M545Readings;
use crate::Result;
use crate::mcap_log::{self, JsonMcapWriter, LogReader, Salvaged, TopicId};

/// The topic M545 samples are written on.
pub const STATE_TOPIC: &str = "/m545/state";
/// The metadata record holding the machine config and conditions (JSON).
pub const MACHINE_METADATA: &str = "excavo.m545.machine";

/// One 100 Hz sample: the readings at `time_s` and the valve setpoints applied from them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct M545Sample {
    /// Time (s).
    pub time_s: f64,
    /// Measured joint positions (boom, dipper, telescope, shovel; rad, rad, m, rad).
    pub joint_pos: [f64; 4],
    /// Measured joint velocities (differentiated).
    pub joint_vel: [f64; 4],
    /// Valve setpoints applied at this step, in [-1, 1].
    pub valve_cmd: [f64; 4],
    /// Engine speed (rpm).
    pub engine_rpm: f64,
    /// Oil temperature (deg C).
    pub oil_temp_c: f64,
}

impl M545Sample {
    /// The sample of `readings` with the setpoints `valve_cmd` applied from them.
    pub fn new(readings: &M545Readings, valve_cmd: [f64; 4]) -> Self {
        Self {
            time_s: readings.time_s,
            joint_pos: readings.joint_pos,
            joint_vel: readings.joint_vel,
            valve_cmd,
            engine_rpm: readings.engine_rpm,
            oil_temp_c: readings.oil_temp_c,
        }
    }
}

const SAMPLE_SCHEMA: &str = r#"{
  "title": "excavo.m545.Sample",
  "description": "One 100 Hz sample of the M545 arm: readings and the valve setpoints applied from them. Joint order: boom, dipper, telescope, shovel.",
  "type": "object",
  "properties": {
    "time_s": {"type": "number", "description": "time (s)"},
    "joint_pos": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "joint positions (rad, rad, m, rad)"},
    "joint_vel": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "joint velocities (rad/s, rad/s, m/s, rad/s)"},
    "valve_cmd": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "pilot-valve setpoints in [-1, 1]"},
    "engine_rpm": {"type": "number", "description": "engine speed (rpm)"},
    "oil_temp_c": {"type": "number", "description": "hydraulic oil temperature (deg C)"}
  },
  "required": ["time_s", "joint_pos", "joint_vel", "valve_cmd", "engine_rpm", "oil_temp_c"]
}"#;

/// The machine description stored beside the samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineRecord {
    /// The machine's parameters.
    pub config: M545Config,
    /// The conditions it started in.
    pub conditions: OperatingConditions,
}

/// Streams M545 samples into an MCAP file (atomically; see [`JsonMcapWriter`]).
pub struct M545LogWriter {
    writer: JsonMcapWriter,
    topic: TopicId,
}

impl M545LogWriter {
    /// Starts a log at `path` describing `machine`.
    pub fn create(path: &Path, machine: &MachineRecord) -> Result<Self> {
        let mut writer = JsonMcapWriter::create(path)?;
        let topic = writer.add_topic(STATE_TOPIC, "excavo.m545.Sample", SAMPLE_SCHEMA)?;
        writer.write_json_metadata(MACHINE_METADATA, machine)?;
        Ok(Self { writer, topic })
    }

    /// Appends one sample.
    pub fn write(&mut self, sample: &M545Sample) -> Result<()> {
        let time_ns = (sample.time_s * 1e9).round().max(0.0) as u64;
        self.writer.write(self.topic, time_ns, sample)
    }

    /// Finishes the file and moves it into place.
    pub fn finish(self) -> Result<()> {
        self.writer.finish()
    }
}

/// A log read back: the machine (when the file is whole) and its samples.
#[derive(Clone, Debug, PartialEq)]
pub struct M545Log {
    /// The machine that produced the samples.
    pub machine: Option<MachineRecord>,
    /// The samples in time order.
    pub samples: Vec<M545Sample>,
}

/// Writes a whole log at once.
pub fn write_log(path: &Path, machine: &MachineRecord, samples: &[M545Sample]) -> Result<()> {
    let mut writer = M545LogWriter::create(path, machine)?;
    for sample in samples {
        writer.write(sample)?;
    }
    writer.finish()
}

/// Reads a log; a truncated or corrupt file is an error ([`crate::Error::DamagedLog`]).
///
/// Use [`read_log_salvage`] to keep the samples before the damage.
pub fn read_log(bytes: &[u8]) -> Result<M545Log> {
    read_log_salvage(bytes)?.whole()
}

/// Reads a log, returning every sample before any damage, and the damage (with its byte
/// offset). A damaged machine record is reported and leaves `machine` empty; the samples stay.
pub fn read_log_salvage(bytes: &[u8]) -> Result<Salvaged<M545Log>> {
    let mut reader = LogReader::new(bytes)?;
    let samples = reader.topic::<M545Sample>(STATE_TOPIC)?;
    let machine = reader.metadata::<MachineRecord>(MACHINE_METADATA);
    Ok(reader.finish(|keep| M545Log { machine, samples: mcap_log::before(samples, keep) }))
}
