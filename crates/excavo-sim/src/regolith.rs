//! cloud-rassor's lunar excavator: NASA's RASSOR 2.0 digging regolith.
//!
//! Today: the robot's parameters ([`RassorConfig`]), its current and power model with a
//! constant-voltage battery ([`PowerConfig`], [`Battery`]), seeded Perlin topography
//! ([`perlin_1d`]), and the paper's fast 2D simulator ([`Rassor2d`]): a line terrain with a
//! configurable scoop depth and wall sloping, the chassis riding the surface, arm angles changed
//! by increments, drums carving the terrain into their bins up to capacity, pseudo time-of-flight
//! sensors and dig-site bounds, recorded to MCAP ([`Rassor2dLogWriter`]). The 3D deformable-heightfield simulator builds on the same
//! robot and power model.

mod config;
mod noise;
mod power;
mod record;
mod sim2d;
mod sim3d;
mod terrain2d;
mod terrain3d;

pub use config::RassorConfig;
pub use noise::{perlin_1d, perlin_2d};
pub use power::{Battery, ExcavationCurrent, PowerConfig};
pub use record::{
    CONFIG_METADATA_2D, Rassor2dLog, Rassor2dLogWriter, STATE_TOPIC_2D, Sample2d, SimRecord2d,
    TERRAIN_TOPIC_2D, TerrainProfile, read_log_2d,
};
pub use sim2d::{Action2d, Config2d, Rassor2d, Readings2d};
pub use sim3d::{Command3d, Config3d, Rassor3d, Readings3d};
pub use terrain2d::{LineTerrain, TerrainConfig2d};
pub use terrain3d::{HeightTerrain, TerrainConfig3d};
