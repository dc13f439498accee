//! Seeded gradient (Perlin) noise for terrain topography.

use rand::RngExt;

use crate::rng_from_seed;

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
            // Quintic fade (Perlin 2002), gradients at the lattice points; 2x keeps the peak
            // near the octave's amplitude.
            let fade = t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
            *h += amp * 2.0 * (g0 * t + fade * (g1 * (t - 1.0) - g0 * t));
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
}
