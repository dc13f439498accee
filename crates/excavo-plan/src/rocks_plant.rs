//! The simulated rock world as a [`Plant`]: primitives run on excavo-sim's [`RocksWorld`], the
//! camera image (when asked for) is the overhead render as `[3, H, W]` floats in [0, 1], and
//! `finish` is the world's open-loop lift and weighing.

use excavo_sim::rocks::{BucketState, Primitive, RocksWorld};

use crate::Result;
use crate::mpc::{Executed, Plant};

/// A [`RocksWorld`] driven by the MPC loop.
pub struct RocksPlant {
    /// The world.
    pub world: RocksWorld,
    /// Whether to render the camera after every primitive (vision models need it; the render
    /// costs a few milliseconds).
    pub images: bool,
}

impl RocksPlant {
    /// A plant over `world`, rendering images if `images`.
    pub fn new(world: RocksWorld, images: bool) -> Self {
        Self { world, images }
    }

    fn image(&self) -> Option<Vec<f32>> {
        self.images.then(|| self.world.image().to_chw())
    }
}

impl Plant for RocksPlant {
    fn observe(&mut self) -> Result<(BucketState, Option<Vec<f32>>)> {
        Ok((self.world.state(), self.image()))
    }

    fn execute(&mut self, action: Primitive) -> Result<Executed> {
        let e = self.world.execute(action, false)?;
        Ok(Executed { state: e.after, image: self.image(), jammed: e.jammed })
    }

    fn finish(&mut self) -> Result<f64> {
        Ok(self.world.lift_and_weigh()?.mass)
    }
}

#[cfg(test)]
mod tests {
    use excavo_sim::rocks::{PrimitiveParams, RocksConfig};

    use super::*;
    use crate::baselines::Follow;
    use crate::cost::CostConfig;
    use crate::mpc::{EpisodeConfig, run_episode};
    use crate::path::{Depth, PathShape, dig_path};

    #[test]
    fn follow_digs_a_shallow_path_in_the_rock_world() {
        let mut world = RocksWorld::new(RocksConfig::default(), 3).unwrap();
        let surface = world.path_surface(0.0);
        let shape = PathShape::default();
        let path = dig_path(&shape, Depth::Shallow, 0.0, &surface).unwrap();
        let start = path.at(0.0);
        world.move_to(start, 0.05, false).unwrap();
        let mut plant = RocksPlant::new(world, false);
        let mut follow = Follow::new(PrimitiveParams::default(), CostConfig::default());
        let episode =
            run_episode(&mut plant, &mut follow, &path, &EpisodeConfig::default()).unwrap();
        assert!(!episode.actions.is_empty());
        assert!(episode.jammed || episode.reached_end || episode.actions.len() >= 10);
        let (state, image) = plant.observe().unwrap();
        assert!(image.is_none());
        assert!(state.pose.x < start.x, "the bucket moved toward the robot: {:?}", state.pose);
    }
}
