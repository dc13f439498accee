//! The simulated rock world as a [`Plant`]: primitives run on excavo-sim's [`RocksWorld`], the
//! camera image (when the model asks for one) is the overhead render as `[C, H, W]` floats
//! ([`CameraInput`]), `finish` is the world's open-loop lift and weighing, and, when recording, every state
//! the plant reaches is kept as a [`TrajectoryStep`] (the data collection's recorder and the
//! trials' logs are this one plant).

use excavo_sim::rocks::{
    BucketState, CameraInput, Capture, Primitive, RocksWorld, Stream, TrajectoryStep,
};

use crate::Result;
use crate::mpc::{Executed, Plant};

/// A [`RocksWorld`] driven by the MPC loop.
pub struct RocksPlant {
    /// The world.
    pub world: RocksWorld,
    /// What the model reads from the camera with every state (vision models need it; the
    /// render costs a few milliseconds), or `None`.
    pub model_images: Option<CameraInput>,
    recording: Option<Capture>,
    steps: Vec<TrajectoryStep>,
}

impl RocksPlant {
    /// A plant over `world`, handing the model images if `model_images` asks for them.
    pub fn new(world: RocksWorld, model_images: Option<CameraInput>) -> Self {
        Self { world, model_images, recording: None, steps: Vec::new() }
    }

    /// Records every state reached from now on (the first at the next `observe`), with images
    /// if `capture` asks for them; [`RocksPlant::take_recording`] hands them over.
    pub fn recording(mut self, capture: Capture) -> Self {
        self.recording = Some(capture);
        self
    }

    /// The states recorded so far (empty when not recording), leaving none behind: the recorded
    /// trajectory ends, and the next `observe` starts a new one.
    pub fn take_recording(&mut self) -> Vec<TrajectoryStep> {
        std::mem::take(&mut self.steps)
    }

    /// Records the current state (if recording) and returns the model's image (if it takes one),
    /// rendering the camera at most once for both.
    fn capture(&mut self, led_here: Option<&excavo_sim::rocks::Execution>) -> Option<Vec<f32>> {
        match self.recording {
            Some(capture) => {
                let step = self.world.record_step(led_here, capture);
                let image = self.model_images.and_then(|input| {
                    input
                        .tensor(step.image.as_ref(), step.height_image.as_ref())
                        .or_else(|| self.render(input))
                });
                self.steps.push(step);
                image
            }
            None => self.model_images.and_then(|input| self.render(input)),
        }
    }

    /// The camera's input for the model, rendered now.
    fn render(&self, input: CameraInput) -> Option<Vec<f32>> {
        let (rgb, height) = self.world.images();
        input.tensor(Some(&rgb), Some(&height))
    }
}

impl Plant for RocksPlant {
    fn observe(&mut self) -> Result<(BucketState, Option<Vec<f32>>)> {
        let image = if self.recording.is_some() && self.steps.is_empty() {
            self.capture(None)
        } else {
            self.model_images.and_then(|input| self.render(input))
        };
        Ok((self.world.state(), image))
    }

    fn execute(&mut self, action: Primitive) -> Result<Executed> {
        let e = self.world.execute(action, Stream::Discard)?;
        let image = self.capture(Some(&e));
        Ok(Executed { state: e.after, image, jammed: e.jammed })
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
    fn follow_digs_a_shallow_path_in_the_rock_world_and_the_plant_records_it() {
        let mut world = RocksWorld::new(RocksConfig::default(), 3).unwrap();
        let surface = world.path_surface(0.0);
        let shape = PathShape::default();
        let path = dig_path(&shape, Depth::Shallow, 0.0, &surface).unwrap();
        let start = path.at(0.0);
        world.move_to(start, 0.05, Stream::Discard).unwrap();
        let mut plant = RocksPlant::new(world, None).recording(Capture::StateOnly);
        let mut follow = Follow::new(PrimitiveParams::default(), CostConfig::default());
        let config = EpisodeConfig { max_actions: 12, ..EpisodeConfig::default() };
        let episode = run_episode(&mut plant, &mut follow, &path, &config).unwrap();
        assert!(!episode.actions.is_empty());
        let steps = plant.take_recording();
        assert_eq!(steps.len(), episode.actions.len() + 1, "the first state and one per action");
        assert!(steps[0].action.is_none() && steps.iter().all(|s| s.image.is_none()));
        let actions: Vec<Primitive> = steps[1..].iter().filter_map(|s| s.action).collect();
        assert_eq!(actions, episode.actions);
        assert_eq!(steps.last().unwrap().jammed, episode.jammed);
        let (state, image) = plant.observe().unwrap();
        assert!(image.is_none());
        assert!(state.pose.x < start.x, "the bucket moved toward the robot: {:?}", state.pose);
        assert_eq!(plant.take_recording().len(), 1, "after a take, observing starts anew");
        plant.observe().unwrap();
        assert!(plant.take_recording().len() == 1, "a second observe adds nothing");
    }

    #[test]
    fn model_images_and_recorded_images_are_the_same_render() {
        for input in [CameraInput::Rgb, CameraInput::RgbHeight] {
            let world = RocksWorld::new(RocksConfig::default(), 4).unwrap();
            let mut plant = RocksPlant::new(world, Some(input)).recording(Capture::WithImage);
            let (_, image) = plant.observe().unwrap();
            let steps = plant.take_recording();
            let s = &steps[0];
            let mut expected = s.image.as_ref().unwrap().to_chw();
            if input == CameraInput::RgbHeight {
                expected.extend(s.height_image.as_ref().unwrap().to_channel());
            }
            assert_eq!(image.unwrap(), expected);
            // Not recording: the same render for the model.
            let (_, again) = plant.observe().unwrap();
            assert_eq!(again.unwrap(), expected);
        }
    }
}
