//! Matrix products on faer, and the thread count they use.
//!
//! All matrices are row-major slices. `gemm` computes `c = alpha * op(a) * op(b) + (beta? c)`
//! where `op` optionally transposes.

use std::sync::atomic::{AtomicUsize, Ordering};

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets how many threads matrix products use (1 = sequential, the default, which is also what
/// makes results independent of the machine's core count).
pub fn set_num_threads(n: usize) {
    THREADS.store(n.max(1), Ordering::Relaxed);
}

/// The thread count matrix products use.
pub fn num_threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// Products below this many multiply-adds run sequentially: splitting them costs more in
/// thread synchronisation than it saves (measured: small per-image convolution products ran
/// twice as slow on 2 threads).
const PARALLEL_MIN_MACS: usize = 1 << 22;

fn par(macs: usize) -> Par {
    match num_threads() {
        n if n > 1 && macs >= PARALLEL_MIN_MACS => Par::rayon(n),
        _ => Par::Seq,
    }
}

/// `c (m x n) = a' (m x k) * b' (k x n)`, accumulating into `c` when `accumulate`.
///
/// `a` is stored `m x k` (or `k x m` when `trans_a`); `b` is stored `k x n` (or `n x k` when
/// `trans_b`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    c: &mut [f32],
    a: &[f32],
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    trans_a: bool,
    trans_b: bool,
    accumulate: bool,
) {
    debug_assert_eq!(c.len(), m * n);
    debug_assert_eq!(a.len(), m * k);
    debug_assert_eq!(b.len(), k * n);
    if m == 0 || n == 0 {
        return;
    }
    let mut dst = MatMut::from_row_major_slice_mut(c, m, n);
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    let lhs = if trans_a {
        MatRef::from_row_major_slice(a, k, m).transpose()
    } else {
        MatRef::from_row_major_slice(a, m, k)
    };
    let rhs = if trans_b {
        MatRef::from_row_major_slice(b, n, k).transpose()
    } else {
        MatRef::from_row_major_slice(b, k, n)
    };
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    matmul(dst, accum, lhs, rhs, 1.0f32, par(m * k * n));
}

/// Adds `bias` to every row of the row-major `rows x bias.len()` matrix `x`.
pub(crate) fn add_row_bias(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += *b;
        }
    }
}

/// Accumulates the column sums of the row-major matrix `x` into `out`.
pub(crate) fn add_col_sums(out: &mut [f32], x: &[f32]) {
    for row in x.chunks_exact(out.len()) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += *v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_matches_a_naive_product_with_all_transposes() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
        let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
        let mut want = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                want[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut c = vec![1.0f32; m * n];
            gemm(
                &mut c,
                if ta { &at } else { &a },
                if tb { &bt } else { &b },
                m,
                k,
                n,
                ta,
                tb,
                false,
            );
            for (x, y) in c.iter().zip(&want) {
                assert!((x - y).abs() < 1e-5);
            }
            gemm(
                &mut c,
                if ta { &at } else { &a },
                if tb { &bt } else { &b },
                m,
                k,
                n,
                ta,
                tb,
                true,
            );
            for (x, y) in c.iter().zip(&want) {
                assert!((x - 2.0 * y).abs() < 1e-5);
            }
        }
    }
}
