//! Dense matrices in the compressed-column form clarabel's QPs take (the Franka IK and the M545
//! IK controller).

use clarabel::algebra::CscMatrix;
use nalgebra::DMatrix;

/// A dense matrix in clarabel's compressed-column form (zeros left out).
pub(crate) fn dense_to_csc(m: &DMatrix<f64>) -> CscMatrix<f64> {
    csc_filtered(m, |_, _| true)
}

/// The upper triangle of a dense matrix (a QP's cost, as clarabel reads it) in compressed-column form.
pub(crate) fn dense_to_csc_upper(m: &DMatrix<f64>) -> CscMatrix<f64> {
    csc_filtered(m, |r, c| r <= c)
}

fn csc_filtered(m: &DMatrix<f64>, keep: impl Fn(usize, usize) -> bool) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for c in 0..cols {
        for r in 0..rows {
            let v = m[(r, c)];
            if v != 0.0 && keep(r, c) {
                rowval.push(r);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}
