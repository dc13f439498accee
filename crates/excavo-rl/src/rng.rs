//! The seeded generator, and its state as serde data so that checkpoints resume bit-identically.

use rand::SeedableRng;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub use excavo_nn::ChaCha8Rng;

/// The seeded generator of excavo (the same stream as `excavo_nn::rng_from_seed`).
pub fn rng_from_seed(seed: u64) -> ChaCha8Rng {
    excavo_nn::rng_from_seed(seed)
}

/// A [`ChaCha8Rng`] that serialises as its exact position in its stream (key, stream, word).
#[derive(Debug, PartialEq, Eq)]
pub struct SerdeRng(pub ChaCha8Rng);

/// Clones continue the same stream from the same position (rand 0.10's generators are not
/// `Clone`, so that copies are made on purpose; env snapshots need them).
impl Clone for SerdeRng {
    fn clone(&self) -> Self {
        let mut rng = ChaCha8Rng::from_seed(self.0.get_seed());
        rng.set_stream(self.0.get_stream());
        rng.set_word_pos(self.0.get_word_pos());
        Self(rng)
    }
}

impl SerdeRng {
    /// A generator seeded from `seed`.
    pub fn from_seed(seed: u64) -> Self {
        Self(rng_from_seed(seed))
    }
}

#[derive(Serialize, Deserialize)]
struct RngState {
    key: [u8; 32],
    stream: u64,
    /// The 128-bit word position as a decimal string (JSON numbers are 64-bit).
    word_pos: String,
}

impl Serialize for SerdeRng {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        RngState {
            key: self.0.get_seed(),
            stream: self.0.get_stream(),
            word_pos: self.0.get_word_pos().to_string(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for SerdeRng {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let state = RngState::deserialize(d)?;
        let word_pos: u128 = state.word_pos.parse().map_err(serde::de::Error::custom)?;
        let mut rng = ChaCha8Rng::from_seed(state.key);
        rng.set_stream(state.stream);
        rng.set_word_pos(word_pos);
        Ok(Self(rng))
    }
}

#[cfg(test)]
mod tests {
    use rand::RngExt;

    use super::*;

    #[test]
    fn serialised_generator_continues_the_same_stream() {
        let mut rng = SerdeRng::from_seed(7);
        for _ in 0..13 {
            let _: u32 = rng.0.random();
        }
        let json = serde_json::to_string(&rng).unwrap();
        let mut back: SerdeRng = serde_json::from_str(&json).unwrap();
        let a: Vec<u64> = (0..5).map(|_| rng.0.random()).collect();
        let b: Vec<u64> = (0..5).map(|_| back.0.random()).collect();
        assert_eq!(a, b);
    }
}
