//! The 2D line terrain: surface heights on a regular grid along x, carved by the drums with a
//! configurable scoop depth per step, and relaxed to an angle of repose so that deep trench walls
//! slope in. Carving and relaxing conserve material exactly: what leaves the line is what the
//! drums took.

use serde::{Deserialize, Serialize};

use super::noise::perlin_1d;
use crate::{Error, Result};

/// How a line terrain is generated and how it yields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainConfig2d {
    /// Length (m): 12 (ours).
    pub length: f64,
    /// Grid spacing (m): 0.02.
    pub dx: f64,
    /// Mean surface height (m): 0, the surface plane.
    pub base_height: f64,
    /// Perlin amplitude of the first octave (m): 0.03.
    pub amplitude: f64,
    /// Wavelength of the first octave (m): 3.
    pub wavelength: f64,
    /// Octaves: 3.
    pub octaves: usize,
    /// Amplitude ratio between octaves: 0.5.
    pub persistence: f64,
    /// Most a drum cuts into a column per step (m): 0.004 (ours).
    pub scoop_depth: f64,
    /// Angle of repose of the walls (rad): 0.6 (about 35 deg, lunar regolith's).
    pub repose_angle: f64,
}

impl Default for TerrainConfig2d {
    fn default() -> Self {
        Self {
            length: 12.0,
            dx: 0.02,
            base_height: 0.0,
            amplitude: 0.03,
            wavelength: 3.0,
            octaves: 3,
            persistence: 0.5,
            scoop_depth: 0.004,
            repose_angle: 0.6,
        }
    }
}

impl TerrainConfig2d {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        let positive = [self.length, self.dx, self.wavelength, self.scoop_depth];
        let ok = positive.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.base_height.is_finite()
            && self.amplitude.is_finite()
            && self.amplitude >= 0.0
            && self.persistence.is_finite()
            && (0.0..std::f64::consts::FRAC_PI_2).contains(&self.repose_angle)
            && self.length / self.dx >= 4.0;
        if !ok {
            return Err(Error::InvalidConfig {
                field: "terrain".into(),
                reason: "length, dx, wavelength, scoop depth > 0; amplitude >= 0; repose angle in [0, pi/2); at least 4 cells".into(),
            });
        }
        if self.length / self.dx > MAX_CELLS_2D as f64 {
            return Err(Error::InvalidConfig {
                field: "terrain.dx".into(),
                reason: format!(
                    "{} m over {} m is {:.0} cells, more than {MAX_CELLS_2D}",
                    self.dx,
                    self.length,
                    self.length / self.dx
                ),
            });
        }
        if !(1..=super::noise::MAX_OCTAVES).contains(&self.octaves) {
            return Err(Error::InvalidConfig {
                field: "terrain.octaves".into(),
                reason: format!("must be 1..={}, got {}", super::noise::MAX_OCTAVES, self.octaves),
            });
        }
        if !(self.persistence > 0.0 && self.persistence <= 1.0) {
            return Err(Error::InvalidConfig {
                field: "terrain.persistence".into(),
                reason: format!("must be in (0, 1], got {}", self.persistence),
            });
        }
        Ok(())
    }
}

/// Most cells of a 2D terrain: 1 mm over a kilometre.
pub const MAX_CELLS_2D: usize = 1_000_000;

/// Sweeps of the repose relaxation after each cut.
const RELAX_PASSES: usize = 3;

/// Surface heights `h[i]` at `x = i * dx`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LineTerrain {
    dx: f64,
    heights: Vec<f64>,
    scoop_depth: f64,
    /// Largest height difference between neighbours the walls keep.
    max_step: f64,
}

/// What one drum did to the terrain in one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cut {
    /// Cross-section of regolith inside the drum circle before the cut (m^2): the engaged area.
    pub engaged_area: f64,
    /// Cross-section removed (m^2).
    pub removed_area: f64,
}

impl LineTerrain {
    /// A terrain from `config` with Perlin topography from `seed`.
    pub fn generate(config: &TerrainConfig2d, seed: u64) -> Result<Self> {
        config.validate()?;
        let n = (config.length / config.dx).round() as usize + 1;
        let noise = perlin_1d(
            seed,
            n,
            config.dx,
            config.amplitude,
            config.wavelength,
            config.octaves,
            config.persistence,
        );
        Ok(Self {
            dx: config.dx,
            heights: noise.iter().map(|h| config.base_height + h).collect(),
            scoop_depth: config.scoop_depth,
            max_step: config.repose_angle.tan() * config.dx,
        })
    }

    /// Grid spacing (m).
    pub fn dx(&self) -> f64 {
        self.dx
    }

    /// The heights.
    pub fn heights(&self) -> &[f64] {
        &self.heights
    }

    /// Length (m).
    pub fn length(&self) -> f64 {
        (self.heights.len() - 1) as f64 * self.dx
    }

    /// The surface height at `x` (linear between samples, clamped at the ends).
    pub fn height_at(&self, x: f64) -> f64 {
        let u = (x / self.dx).clamp(0.0, (self.heights.len() - 1) as f64);
        let i = (u as usize).min(self.heights.len() - 2);
        let t = u - i as f64;
        self.heights[i] + t * (self.heights[i + 1] - self.heights[i])
    }

    /// Cross-section of material above height 0 per unit width (m^2): `sum h dx`.
    pub fn area(&self) -> f64 {
        self.heights.iter().sum::<f64>() * self.dx
    }

    /// Index range of columns under a circle at `cx` of radius `r`.
    fn span(&self, cx: f64, r: f64) -> std::ops::Range<usize> {
        let lo = ((cx - r) / self.dx).ceil().max(0.0) as usize;
        let hi =
            (((cx + r) / self.dx).floor() + 1.0).clamp(0.0, self.heights.len() as f64) as usize;
        lo.min(hi)..hi
    }

    /// A drum (circle at `(cx, cy)`, radius `r`) cuts every column whose surface lies above the
    /// circle's lower edge, by at most the scoop depth and never below the edge, taking at most
    /// `max_area` in all (the drum's free capacity; cuts are scaled down together). The walls
    /// around the cut are then relaxed to the angle of repose.
    pub fn carve(&mut self, cx: f64, cy: f64, r: f64, max_area: f64) -> Cut {
        let span = self.span(cx, r);
        let mut cut = Cut::default();
        let mut cuts = [0.0f64; 64];
        let mut planned = 0.0;
        for (k, i) in span.clone().enumerate() {
            let x = i as f64 * self.dx;
            let half = (r * r - (x - cx) * (x - cx)).max(0.0).sqrt();
            let (low, high) = (cy - half, cy + half);
            let h = self.heights[i];
            cut.engaged_area += (h.min(high) - low).max(0.0) * self.dx;
            let c = (h - low).clamp(0.0, self.scoop_depth);
            if k < cuts.len() {
                cuts[k] = c;
                planned += c * self.dx;
            }
        }
        if planned > 0.0 {
            let scale = (max_area.max(0.0) / planned).min(1.0);
            for (k, i) in span.clone().enumerate().take(cuts.len()) {
                self.heights[i] -= cuts[k] * scale;
            }
            cut.removed_area = planned * scale;
            self.relax(span, RELAX_PASSES);
        }
        cut
    }

    /// Moves material between neighbours whose height difference exceeds the angle of repose,
    /// in `passes` sweeps over `span` widened by one column per sweep on each side, stopping
    /// early once a sweep changes nothing. Each exchange conserves material. A cut is a few
    /// millimetres, so a few sweeps per step keep the walls near the repose angle; [`settle`]
    /// runs to convergence.
    ///
    /// [`settle`]: LineTerrain::settle
    fn relax(&mut self, span: std::ops::Range<usize>, passes: usize) {
        let n = self.heights.len();
        let tolerance = 1e-12;
        for pass in 1..=passes {
            let lo = span.start.saturating_sub(pass);
            let hi = (span.end + pass).min(n - 1);
            let mut worst = 0.0f64;
            for i in lo..hi {
                let d = self.heights[i] - self.heights[i + 1];
                let excess = d.abs() - self.max_step;
                if excess > tolerance {
                    let shift = 0.5 * excess * d.signum();
                    self.heights[i] -= shift;
                    self.heights[i + 1] += shift;
                    worst = worst.max(excess);
                }
            }
            if worst <= tolerance {
                break;
            }
        }
    }

    /// Relaxes the whole line until no neighbour difference exceeds the angle of repose.
    pub fn settle(&mut self) {
        let n = self.heights.len();
        self.relax(0..n, 64 * n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> LineTerrain {
        let config = TerrainConfig2d { amplitude: 0.0, length: 2.0, ..TerrainConfig2d::default() };
        LineTerrain::generate(&config, 0).unwrap()
    }

    #[test]
    fn carving_conserves_material_and_respects_capacity() {
        let mut t = flat();
        let before = t.area();
        let mut removed = 0.0;
        for _ in 0..200 {
            removed += t.carve(1.0, 0.1, 0.18, 1.0).removed_area;
        }
        assert!(removed > 0.0);
        assert!((before - t.area() - removed).abs() < 1e-12);
        // Never below the drum's lower edge (a few mm of repose smoothing aside, at its bottom).
        assert!(t.height_at(1.0) >= 0.1 - 0.18 - 1e-9);
        let cap = t.carve(1.1, 0.0, 0.18, 1e-4).removed_area;
        assert!(cap <= 1e-4 + 1e-15);
    }

    #[test]
    fn a_drum_above_the_surface_takes_nothing() {
        let mut t = flat();
        let cut = t.carve(1.0, 0.5, 0.18, 1.0);
        assert_eq!(cut, Cut::default());
    }

    #[test]
    fn walls_slope_to_the_angle_of_repose() {
        let mut t = flat();
        for _ in 0..400 {
            t.carve(1.0, -0.05, 0.18, 1.0);
        }
        let before = t.area();
        t.settle();
        assert!((t.area() - before).abs() < 1e-12, "settling conserves material");
        let max = t.max_step;
        assert!(t.heights().windows(2).all(|w| (w[1] - w[0]).abs() <= max + 1e-9));
    }
}
