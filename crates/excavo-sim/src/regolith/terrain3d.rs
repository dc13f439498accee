//! The 3D deformable terrain: a heightfield of vertices on a square grid (5 cm by default) with
//! Perlin topography, split into square tiles (the paper's 1 m tiles) that become rapier
//! heightfield colliders, so that a dig rebuilds only the tiles it touched.
//!
//! Volume is measured as `sum h * cell^2` over the vertices; depressing the terrain by a volume
//! changes that sum by exactly the volume.

use serde::{Deserialize, Serialize};

use super::noise::perlin_2d;
use crate::{Error, Result};

/// How the 3D terrain is generated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainConfig3d {
    /// Extent along x, the dig axis (m): 8.
    pub length: f64,
    /// Extent along z (m): 4.
    pub width: f64,
    /// Vertex spacing (m): 0.05.
    pub cell: f64,
    /// Vertices per tile side, minus one (cells per tile): 20 (1 m tiles).
    pub tile_cells: usize,
    /// Perlin amplitude (m): 0.03.
    pub amplitude: f64,
    /// First-octave wavelength (m): 3.
    pub wavelength: f64,
    /// Octaves: 3.
    pub octaves: usize,
    /// A constant slope along x (rad), for tests and hillsides: 0.
    pub slope: f64,
}

impl Default for TerrainConfig3d {
    fn default() -> Self {
        Self {
            length: 8.0,
            width: 4.0,
            cell: 0.05,
            tile_cells: 20,
            amplitude: 0.03,
            wavelength: 3.0,
            octaves: 3,
            slope: 0.0,
        }
    }
}

impl TerrainConfig3d {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        let ok = [self.length, self.width, self.cell, self.wavelength]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
            && self.amplitude.is_finite()
            && self.amplitude >= 0.0
            && self.slope.is_finite()
            && self.slope.abs() < 0.5
            && self.tile_cells >= 2
            && (self.length / self.cell).round() as usize >= self.tile_cells
            && (self.width / self.cell).round() as usize >= self.tile_cells;
        if !ok {
            return Err(Error::InvalidConfig {
                field: "terrain3d".into(),
                reason: "sizes > 0, at least one tile each way, |slope| < 0.5 rad".into(),
            });
        }
        let cells = (self.length / self.cell).round() * (self.width / self.cell).round();
        if cells > MAX_CELLS_3D as f64 {
            return Err(Error::InvalidConfig {
                field: "terrain3d.cell".into(),
                reason: format!(
                    "{} m cells over {} x {} m are {cells:.0}, more than {MAX_CELLS_3D}",
                    self.cell, self.length, self.width
                ),
            });
        }
        if !(1..=super::noise::MAX_OCTAVES).contains(&self.octaves) {
            return Err(Error::InvalidConfig {
                field: "terrain3d.octaves".into(),
                reason: format!("must be 1..={}, got {}", super::noise::MAX_OCTAVES, self.octaves),
            });
        }
        Ok(())
    }
}

/// Most cells of a 3D height map (80 MB of heights).
pub const MAX_CELLS_3D: usize = 10_000_000;

/// Heights `h[iz * nx + ix]` at `(x, z) = (ix, iz) * cell`, with per-tile dirty flags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightTerrain {
    cell: f64,
    nx: usize,
    nz: usize,
    tile_cells: usize,
    heights: Vec<f64>,
    dirty: Vec<bool>,
}

impl HeightTerrain {
    /// A terrain from `config` with topography from `seed`; the size is rounded to whole tiles.
    pub fn generate(config: &TerrainConfig3d, seed: u64) -> Result<Self> {
        config.validate()?;
        let t = config.tile_cells;
        let tiles_x = ((config.length / config.cell).round() as usize / t).max(1);
        let tiles_z = ((config.width / config.cell).round() as usize / t).max(1);
        let (nx, nz) = (tiles_x * t + 1, tiles_z * t + 1);
        let noise = perlin_2d(
            seed,
            (nx, nz),
            config.cell,
            config.amplitude,
            config.wavelength,
            config.octaves,
            0.5,
        );
        let heights = noise
            .iter()
            .enumerate()
            .map(|(k, h)| h + (k % nx) as f64 * config.cell * config.slope.tan())
            .collect();
        Ok(Self {
            cell: config.cell,
            nx,
            nz,
            tile_cells: t,
            heights,
            dirty: vec![true; tiles_x * tiles_z],
        })
    }

    /// Vertex spacing (m).
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// Vertices along x and z.
    pub fn dims(&self) -> (usize, usize) {
        (self.nx, self.nz)
    }

    /// Extent (m) along x and z.
    pub fn extent(&self) -> (f64, f64) {
        ((self.nx - 1) as f64 * self.cell, (self.nz - 1) as f64 * self.cell)
    }

    /// The heights, row-major by z.
    pub fn heights(&self) -> &[f64] {
        &self.heights
    }

    /// Sets vertex `(ix, iz)` (marking its tiles for rebuilding); an index outside the grid or a
    /// non-finite height is an error and changes nothing.
    pub fn set(&mut self, ix: usize, iz: usize, h: f64) -> Result<()> {
        if ix >= self.nx || iz >= self.nz || !h.is_finite() {
            return Err(Error::invalid_config(
                "terrain vertex",
                format!(
                    "({ix}, {iz}) = {h} is outside the {} x {} grid or not finite",
                    self.nx, self.nz
                ),
            ));
        }
        self.heights[iz * self.nx + ix] = h;
        self.mark(ix, iz);
        Ok(())
    }

    /// `sum h cell^2` (m^3).
    pub fn volume(&self) -> f64 {
        self.heights.iter().sum::<f64>() * self.cell * self.cell
    }

    /// Bilinear height at `(x, z)`, clamped to the grid.
    pub fn height_at(&self, x: f64, z: f64) -> f64 {
        let u = (x / self.cell).clamp(0.0, (self.nx - 1) as f64);
        let v = (z / self.cell).clamp(0.0, (self.nz - 1) as f64);
        let (i, j) = ((u as usize).min(self.nx - 2), (v as usize).min(self.nz - 2));
        let (tu, tv) = (u - i as f64, v - j as f64);
        let h = |a: usize, b: usize| self.heights[b * self.nx + a];
        let a = h(i, j) + tu * (h(i + 1, j) - h(i, j));
        let b = h(i, j + 1) + tu * (h(i + 1, j + 1) - h(i, j + 1));
        a + tv * (b - a)
    }

    fn tiles(&self) -> (usize, usize) {
        ((self.nx - 1) / self.tile_cells, (self.nz - 1) / self.tile_cells)
    }

    fn mark(&mut self, ix: usize, iz: usize) {
        let (tx, tz) = self.tiles();
        let t = self.tile_cells;
        // A vertex on a tile edge belongs to both tiles.
        for a in [ix.saturating_sub(1) / t, ix / t] {
            for b in [iz.saturating_sub(1) / t, iz / t] {
                if a < tx && b < tz {
                    self.dirty[b * tx + a] = true;
                }
            }
        }
    }

    /// Tiles changed since the last call, as `(tile x, tile z)`, clearing the flags.
    pub fn take_dirty(&mut self) -> Vec<(usize, usize)> {
        let (tx, _) = self.tiles();
        let out = self
            .dirty
            .iter()
            .enumerate()
            .filter(|(_, d)| **d)
            .map(|(k, _)| (k % tx, k / tx))
            .collect();
        self.dirty.iter_mut().for_each(|d| *d = false);
        out
    }

    /// The `(tile_cells + 1)^2` heights of a tile, column-major with rows along z (parry's
    /// heightfield layout), and its centre.
    pub fn tile(&self, tx: usize, tz: usize) -> (Vec<f32>, (f64, f64)) {
        let t = self.tile_cells;
        let mut data = Vec::with_capacity((t + 1) * (t + 1));
        for j in 0..=t {
            for i in 0..=t {
                data.push(self.heights[(tz * t + i) * self.nx + tx * t + j] as f32);
            }
        }
        let centre = (
            ((tx * t) as f64 + 0.5 * t as f64) * self.cell,
            ((tz * t) as f64 + 0.5 * t as f64) * self.cell,
        );
        (data, centre)
    }

    /// Lowers the vertices inside a drum (axis along z at `(cx, cy)`, radius `r`, spanning
    /// `cz +- length / 2`) towards the drum's lower edge by `volume` in all (less if less is
    /// inside), each in proportion to its depth inside; returns the volume removed.
    pub fn depress(
        &mut self,
        (cx, cy, cz): (f64, f64, f64),
        r: f64,
        length: f64,
        volume: f64,
    ) -> f64 {
        let c = self.cell;
        let ix0 = ((cx - r) / c).ceil().max(0.0) as usize;
        let ix1 = (((cx + r) / c).floor().max(0.0) as usize).min(self.nx - 1);
        let iz0 = ((cz - 0.5 * length) / c).ceil().max(0.0) as usize;
        let iz1 = (((cz + 0.5 * length) / c).floor().max(0.0) as usize).min(self.nz - 1);
        if ix0 > ix1 || iz0 > iz1 || volume <= 0.0 {
            return 0.0;
        }
        let low = |ix: usize| {
            let dx = ix as f64 * c - cx;
            cy - (r * r - dx * dx).max(0.0).sqrt()
        };
        let mut inside = 0.0;
        for iz in iz0..=iz1 {
            for ix in ix0..=ix1 {
                inside += (self.heights[iz * self.nx + ix] - low(ix)).max(0.0);
            }
        }
        let available = inside * c * c;
        if available <= 0.0 {
            return 0.0;
        }
        let f = (volume / available).min(1.0);
        for iz in iz0..=iz1 {
            for ix in ix0..=ix1 {
                let k = iz * self.nx + ix;
                let depth = (self.heights[k] - low(ix)).max(0.0);
                if depth > 0.0 {
                    self.heights[k] -= f * depth;
                    self.mark(ix, iz);
                }
            }
        }
        f * available
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depressing_removes_exactly_the_volume() {
        let config = TerrainConfig3d { amplitude: 0.0, ..TerrainConfig3d::default() };
        let mut t = HeightTerrain::generate(&config, 0).unwrap();
        t.take_dirty();
        let before = t.volume();
        let removed = t.depress((2.0, 0.1, 2.0), 0.18, 0.6, 1e-3);
        assert!((removed - 1e-3).abs() < 1e-12);
        assert!((before - t.volume() - removed).abs() < 1e-12);
        assert_eq!(t.take_dirty(), vec![(1, 1), (2, 1), (1, 2), (2, 2)], "only the touched tiles");
        // A drum above the surface removes nothing.
        assert_eq!(t.depress((3.0, 0.5, 2.0), 0.18, 0.6, 1.0), 0.0);
    }
}
