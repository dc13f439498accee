//! Seeded gradient (Perlin) noise for terrain topography.

use rand::RngExt;

use crate::rng_from_seed;

/// Perlin's quintic fade (2002): 0 and 1 at the lattice points with zero first and second
/// derivatives.
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Most octaves of fractal noise: past 16, each octave's wavelength is below 1/65536 of the
/// first's, finer than any terrain cell.
pub const MAX_OCTAVES: usize = 16;

/// `n` samples at spacing `dx` of fractal 1D Perlin noise: `octaves` octaves starting at
/// wavelength `wavelength` (m), each half the wavelength and `persistence` times the amplitude
/// of the one before, scaled so the first has amplitude `amplitude` (m).
pub fn perlin_1d(
    seed: u64,
    n: usize,
    dx: f64,
    amplitude: f64,
    wavelength: f64,
    octaves: usize,
    persistence: f64,
) -> Vec<f64> {
    let mut rng = rng_from_seed(seed);
    let mut out = vec![0.0; n];
    let (mut amp, mut lambda) = (amplitude, wavelength);
    for _ in 0..octaves {
        let cells = ((n as f64 * dx) / lambda).ceil() as usize + 2;
        let gradients: Vec<f64> = (0..cells).map(|_| rng.random_range(-1.0..1.0)).collect();
        for (i, h) in out.iter_mut().enumerate() {
            let u = i as f64 * dx / lambda;
            let c = u.floor() as usize;
            let t = u - c as f64;
            let (g0, g1) = (gradients[c], gradients[c + 1]);
            // Gradients at the lattice points; 2x keeps the peak near the octave's amplitude.
            *h += amp * 2.0 * (g0 * t + fade(t) * (g1 * (t - 1.0) - g0 * t));
        }
        amp *= persistence;
        lambda /= 2.0;
    }
    out
}

/// `nx x nz` samples (row-major by z) at spacing `dx` of fractal 2D Perlin noise, with the
/// octave scheme of [`perlin_1d`].
pub fn perlin_2d(
    seed: u64,
    (nx, nz): (usize, usize),
    dx: f64,
    amplitude: f64,
    wavelength: f64,
    octaves: usize,
    persistence: f64,
) -> Vec<f64> {
    let mut rng = rng_from_seed(seed);
    let mut out = vec![0.0; nx * nz];
    let (mut amp, mut lambda) = (amplitude, wavelength);
    for _ in 0..octaves {
        let cx = ((nx as f64 * dx) / lambda).ceil() as usize + 2;
        let cz = ((nz as f64 * dx) / lambda).ceil() as usize + 2;
        let grads: Vec<(f64, f64)> = (0..cx * cz)
            .map(|_| {
                let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                (a.cos(), a.sin())
            })
            .collect();
        for iz in 0..nz {
            for ix in 0..nx {
                let (u, v) = (ix as f64 * dx / lambda, iz as f64 * dx / lambda);
                let (i, j) = (u.floor() as usize, v.floor() as usize);
                let (tu, tv) = (u - i as f64, v - j as f64);
                let dot = |gi: usize, gj: usize, du: f64, dv: f64| {
                    let g = grads[gj * cx + gi];
                    g.0 * du + g.1 * dv
                };
                let n00 = dot(i, j, tu, tv);
                let n10 = dot(i + 1, j, tu - 1.0, tv);
                let n01 = dot(i, j + 1, tu, tv - 1.0);
                let n11 = dot(i + 1, j + 1, tu - 1.0, tv - 1.0);
                let (fu, fv) = (fade(tu), fade(tv));
                let a = n00 + fu * (n10 - n00);
                let b = n01 + fu * (n11 - n01);
                out[iz * nx + ix] += amp * 1.5 * (a + fv * (b - a));
            }
        }
        amp *= persistence;
        lambda /= 2.0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_bounded_and_smooth() {
        let a = perlin_1d(3, 1000, 0.01, 0.05, 2.0, 4, 0.5);
        assert_eq!(a, perlin_1d(3, 1000, 0.01, 0.05, 2.0, 4, 0.5));
        assert_ne!(a, perlin_1d(4, 1000, 0.01, 0.05, 2.0, 4, 0.5));
        assert!(a.iter().all(|h| h.abs() < 0.2));
        let max_step = a.windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max);
        assert!(max_step < 0.01, "smooth at 1 cm spacing: {max_step}");
        assert!(a.iter().any(|h| h.abs() > 0.005), "not flat");
    }

    #[test]
    fn two_dimensional_noise_is_seeded_and_smooth() {
        let a = perlin_2d(3, (80, 40), 0.05, 0.05, 2.0, 3, 0.5);
        assert_eq!(a, perlin_2d(3, (80, 40), 0.05, 0.05, 2.0, 3, 0.5));
        assert!(a.iter().all(|h| h.abs() < 0.2));
        let step = a
            .chunks(80)
            .flat_map(|row| row.windows(2).map(|w| (w[1] - w[0]).abs()))
            .fold(0.0, f64::max);
        assert!(step < 0.03, "{step}");
    }
}
