//! The bucket's pose and the paper's action space: +-x, +-y, +-z moves of 1.5 cm at 1 cm/s,
//! +-0.1 rad pitch at 1 rad/s, and a 4 s wiggle along x (2 cm, 1 Hz sine); one-hot encodings have
//! a tenth slot for the null action that pads trajectory starts.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The bucket pose in the world frame: position (m) and pitch about world y (rad).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BucketPose {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m), up.
    pub z: f64,
    /// Pitch about world y (rad).
    pub pitch: f64,
}

impl BucketPose {
    /// The pose as `[x, y, z, pitch]`.
    pub fn to_array(self) -> [f64; 4] {
        [self.x, self.y, self.z, self.pitch]
    }

    /// A pose from `[x, y, z, pitch]`.
    pub fn from_array(a: [f64; 4]) -> Self {
        Self { x: a[0], y: a[1], z: a[2], pitch: a[3] }
    }

    /// This pose moved by `delta = [dx, dy, dz, dpitch]`.
    pub fn offset(self, delta: [f64; 4]) -> Self {
        Self {
            x: self.x + delta[0],
            y: self.y + delta[1],
            z: self.z + delta[2],
            pitch: self.pitch + delta[3],
        }
    }
}

/// What the planner's models predict and the world reports after a primitive: the bucket pose
/// and the contact force on the bucket (world frame, N).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BucketState {
    /// The pose.
    pub pose: BucketPose,
    /// Contact force `[Fx, Fy, Fz]` (N).
    pub force: [f64; 3],
}

impl BucketState {
    /// `|F|`.
    pub fn force_norm(&self) -> f64 {
        self.force.iter().map(|f| f * f).sum::<f64>().sqrt()
    }
}

/// One of the nine motion primitives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Primitive {
    /// +x by one step.
    XPlus,
    /// -x by one step.
    XMinus,
    /// +y by one step.
    YPlus,
    /// -y by one step.
    YMinus,
    /// +z (up) by one step.
    ZPlus,
    /// -z (down) by one step.
    ZMinus,
    /// Pitch up by one pitch step.
    PitchPlus,
    /// Pitch down by one pitch step.
    PitchMinus,
    /// The x wiggle (no net displacement).
    Wiggle,
}

/// How many motion primitives there are (the branching factor of every action tree).
pub const N_PRIMITIVES: usize = 9;

/// Index of the null (padding) action in one-hot encodings: the slot after the primitives.
pub const NULL_ACTION: usize = N_PRIMITIVES;

/// Width of the one-hot action encoding: the nine primitives and the null action.
pub const N_ACTION_SLOTS: usize = N_PRIMITIVES + 1;

impl Primitive {
    /// All nine, in index order.
    pub const ALL: [Primitive; N_PRIMITIVES] = [
        Self::XPlus,
        Self::XMinus,
        Self::YPlus,
        Self::YMinus,
        Self::ZPlus,
        Self::ZMinus,
        Self::PitchPlus,
        Self::PitchMinus,
        Self::Wiggle,
    ];

    /// The index in `0..9` (the one-hot slot).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The primitive of index `i`; the null action and anything larger is an error.
    pub fn from_index(i: usize) -> Result<Self> {
        Self::ALL.get(i).copied().ok_or_else(|| Error::InvalidConfig {
            field: "primitive index".into(),
            reason: format!(
                "{i} is not in 0..{N_PRIMITIVES} ({NULL_ACTION} is the null padding action, never executed)"
            ),
        })
    }

    /// Whether it is one of the six Cartesian moves.
    pub fn is_translation(self) -> bool {
        self.index() < 6
    }
}

/// The primitives' parameters (the paper's values by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrimitiveParams {
    /// Length of a Cartesian move (m): 0.015.
    pub step: f64,
    /// Speed of a Cartesian move (m/s): 0.01.
    pub speed: f64,
    /// Pitch change (rad): 0.1.
    pub pitch_step: f64,
    /// Pitch rate (rad/s): 1.
    pub pitch_rate: f64,
    /// Wiggle duration (s): 4.
    pub wiggle_duration: f64,
    /// Wiggle amplitude along x (m): 0.02.
    pub wiggle_amplitude: f64,
    /// Wiggle frequency (Hz): 1.
    pub wiggle_frequency: f64,
}

impl Default for PrimitiveParams {
    fn default() -> Self {
        Self {
            step: 0.015,
            speed: 0.01,
            pitch_step: 0.1,
            pitch_rate: 1.0,
            wiggle_duration: 4.0,
            wiggle_amplitude: 0.02,
            wiggle_frequency: 1.0,
        }
    }
}

impl PrimitiveParams {
    /// Checks every value is finite and positive.
    pub fn validate(&self) -> Result<()> {
        let values = [
            self.step,
            self.speed,
            self.pitch_step,
            self.pitch_rate,
            self.wiggle_duration,
            self.wiggle_amplitude,
            self.wiggle_frequency,
        ];
        if values.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(Error::InvalidConfig {
                field: "primitives".into(),
                reason: "every parameter must be finite and > 0".into(),
            });
        }
        Ok(())
    }

    /// How long `p` takes (s): 1.5 s for a move, 0.1 s for a pitch step, 4 s for the wiggle.
    pub fn duration(&self, p: Primitive) -> f64 {
        match p {
            Primitive::PitchPlus | Primitive::PitchMinus => self.pitch_step / self.pitch_rate,
            Primitive::Wiggle => self.wiggle_duration,
            _ => self.step / self.speed,
        }
    }

    /// The commanded net change `[dx, dy, dz, dpitch]` of `p` (zero for the wiggle).
    pub fn displacement(&self, p: Primitive) -> [f64; 4] {
        self.offset_at(p, self.duration(p))
    }

    /// The commanded offset from the start pose `t` seconds into `p` (clamped to its duration):
    /// constant velocity for moves and pitch steps, `A sin(2 pi f t)` along x for the wiggle.
    pub fn offset_at(&self, p: Primitive, t: f64) -> [f64; 4] {
        let t = t.clamp(0.0, self.duration(p));
        let (s, r) = (self.speed * t, self.pitch_rate * t);
        match p {
            Primitive::XPlus => [s, 0.0, 0.0, 0.0],
            Primitive::XMinus => [-s, 0.0, 0.0, 0.0],
            Primitive::YPlus => [0.0, s, 0.0, 0.0],
            Primitive::YMinus => [0.0, -s, 0.0, 0.0],
            Primitive::ZPlus => [0.0, 0.0, s, 0.0],
            Primitive::ZMinus => [0.0, 0.0, -s, 0.0],
            Primitive::PitchPlus => [0.0, 0.0, 0.0, r],
            Primitive::PitchMinus => [0.0, 0.0, 0.0, -r],
            Primitive::Wiggle => {
                let phase = 2.0 * std::f64::consts::PI * self.wiggle_frequency * t;
                // A whole number of periods ends where it began; say so exactly.
                let x = if t >= self.wiggle_duration
                    && (self.wiggle_duration * self.wiggle_frequency).fract() == 0.0
                {
                    0.0
                } else {
                    self.wiggle_amplitude * phase.sin()
                };
                [x, 0.0, 0.0, 0.0]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_parameters() {
        let p = PrimitiveParams::default();
        assert!((p.duration(Primitive::XMinus) - 1.5).abs() < 1e-12);
        assert!((p.duration(Primitive::PitchPlus) - 0.1).abs() < 1e-12);
        assert_eq!(p.duration(Primitive::Wiggle), 4.0);
        assert_eq!(p.displacement(Primitive::ZMinus), [0.0, 0.0, -0.015, 0.0]);
        assert_eq!(p.displacement(Primitive::Wiggle), [0.0; 4]);
        let quarter = p.offset_at(Primitive::Wiggle, 0.25);
        assert!((quarter[0] - 0.02).abs() < 1e-12);
    }

    #[test]
    fn indices_round_trip_and_null_is_not_a_primitive() {
        for (i, p) in Primitive::ALL.iter().enumerate() {
            assert_eq!(p.index(), i);
            assert_eq!(Primitive::from_index(i).unwrap(), *p);
        }
        assert!(Primitive::from_index(NULL_ACTION).is_err());
    }
}
