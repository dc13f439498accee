//! The true rock world as a planner's model (ours, beyond the paper): an upper bound that
//! separates model error from planner error. [`OraclePlant`] publishes a snapshot of its world
//! at every observation and step; [`OracleModel`], holding a world of the same pile, restores
//! that snapshot and executes each candidate sequence for real. It is slow (every predicted step
//! is a simulated primitive), so it suits random shooting with tens of sequences at k <= 3.

use std::sync::{Arc, Mutex};

use excavo_sim::rocks::{BucketState, Primitive, RocksSnapshot, RocksWorld, Stream};

use crate::model::{DynamicsModel, History, check_predictions, check_sequences};
use crate::mpc::{Executed, Plant};
use crate::rocks_plant::RocksPlant;
use crate::{Error, Result};

/// Where a plant leaves its world's latest snapshot for the oracle.
pub type SnapshotSlot = Arc<Mutex<Option<RocksSnapshot>>>;

/// A [`RocksPlant`] that leaves a snapshot of its world in `slot` whenever its state changes.
pub struct OraclePlant<'a> {
    /// The plant.
    pub plant: &'a mut RocksPlant,
    /// The snapshot's slot, shared with the [`OracleModel`].
    pub slot: SnapshotSlot,
}

impl OraclePlant<'_> {
    fn publish(&self) {
        *self.slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(self.plant.world.snapshot());
    }
}

impl Plant for OraclePlant<'_> {
    fn observe(&mut self) -> Result<(BucketState, Option<Vec<f32>>)> {
        let seen = self.plant.observe()?;
        self.publish();
        Ok(seen)
    }

    fn execute(&mut self, action: Primitive) -> Result<Executed> {
        let done = self.plant.execute(action)?;
        self.publish();
        Ok(done)
    }

    fn finish(&mut self) -> Result<f64> {
        self.plant.finish()
    }
}

/// The true world as a [`DynamicsModel`]: `world` (of the plant's pile) restored to the slot's
/// snapshot for every sequence.
pub struct OracleModel {
    world: RocksWorld,
    slot: SnapshotSlot,
}

impl OracleModel {
    /// An oracle over `world`, which must hold the plant's pile, reading `slot`.
    pub fn new(world: RocksWorld, slot: SnapshotSlot) -> Self {
        Self { world, slot }
    }
}

impl DynamicsModel for OracleModel {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn history_len(&self) -> usize {
        1
    }

    /// Executes each sequence in the world from the plant's current state. After a jam (or an
    /// unreachable pose, where nothing moves) the remaining states are the last one.
    fn predict(
        &mut self,
        _history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        check_sequences(sequences, k)?;
        let snapshot = self
            .slot
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
            .ok_or_else(|| Error::Plant("the oracle has no snapshot of the plant".into()))?;
        let mut out = Vec::with_capacity(sequences.len());
        for sequence in sequences.chunks(k) {
            self.world.restore(&snapshot)?;
            let mut state = self.world.state();
            let mut stopped = false;
            for &action in sequence {
                if !stopped {
                    match self.world.execute(action, Stream::Discard) {
                        Ok(e) => {
                            state = e.after;
                            stopped = e.jammed;
                        }
                        Err(excavo_sim::Error::Unreachable { .. }) => {}
                        Err(e) => return Err(e.into()),
                    }
                }
                out.push(state);
            }
        }
        check_predictions(self.name(), &out, sequences.len())?;
        Ok(out)
    }
}
