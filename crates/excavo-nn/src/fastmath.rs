//! Vectorisable `exp`, `sigmoid` and `tanh` for the hot loops (the GRU gates, attention scores).
//!
//! `libm`'s `expf` is a call per element that the compiler cannot vectorise; the planner evaluates
//! tens of millions of gate activations per decision. This `exp` is Cephes' `expf` scheme (range
//! reduction by ln 2 in two parts, a degree-5 polynomial, the exponent set through the bits), with
//! a maximum relative error of about 2 ulp over the clamped range — far below the models' f32
//! noise — and only straight-line arithmetic, so loops over slices auto-vectorise even for the
//! baseline x86-64 target (SSE2): the rounding uses the 1.5 * 2^23 "magic number" instead of
//! `floor` (a libm call without SSE4.1), and the exponent comes from the same bits.

const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
const LOG2E: f32 = std::f32::consts::LOG2_E;

/// `e^x`, clamped to `[-87, 88]` in the argument (no infinities or denormals).
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer in the low bits
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let n_bits = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_2e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 5.0e-1;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits((n_bits.wrapping_add(127) as u32) << 23)
}

/// The logistic function.
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// Hyperbolic tangent, as `1 - 2 / (e^{2x} + 1)` (absolute error ~1e-7).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

#[cfg(test)]
mod tests {
    #[test]
    fn matches_std_closely() {
        let mut worst_exp = 0.0f32;
        let mut worst_tanh = 0.0f32;
        let mut worst_sig = 0.0f32;
        for i in -200_000..=200_000 {
            let x = i as f32 * 4e-4;
            worst_exp = worst_exp.max(((super::exp(x) - x.exp()) / x.exp()).abs());
            worst_tanh = worst_tanh.max((super::tanh(x) - x.tanh()).abs());
            worst_sig = worst_sig.max((super::sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs());
        }
        assert!(worst_exp < 5e-7, "exp rel error {worst_exp}");
        assert!(worst_tanh < 3e-7, "tanh abs error {worst_tanh}");
        assert!(worst_sig < 2e-7, "sigmoid abs error {worst_sig}");
        assert!(super::exp(-1000.0) > 0.0 && super::exp(1000.0).is_finite());
    }
}
