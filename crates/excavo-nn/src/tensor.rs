//! Dense row-major f32 tensors, batch-major: the first dimension is the batch.

use crate::{Error, Result};

/// A dense f32 tensor in row-major order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Tensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl Tensor {
    /// Most elements one tensor may hold (2^32, 16 GiB of f32): sizes from outside are checked
    /// against it ([`Tensor::try_zeros`], [`Tensor::from_vec`], the layers' configs).
    pub const MAX_ELEMENTS: usize = 1 << 32;

    /// The element count of `shape`, if it is at most [`Tensor::MAX_ELEMENTS`].
    pub fn checked_len(shape: &[usize]) -> Option<usize> {
        shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).filter(|&n| n <= Self::MAX_ELEMENTS)
    }

    /// A tensor of zeros, for shapes the caller has checked (layers build theirs from validated
    /// configs).
    ///
    /// # Panics
    /// If the element count overflows or exceeds [`Tensor::MAX_ELEMENTS`], with a message naming
    /// the shape (never an overflow or an allocation failure). Shapes that come from input (a
    /// file, a config) go through [`Tensor::try_zeros`], which returns the error instead.
    pub fn zeros(shape: &[usize]) -> Self {
        Self { shape: shape.to_vec(), data: vec![0.0; Self::len_or_panic("zeros", shape)] }
    }

    fn len_or_panic(what: &str, shape: &[usize]) -> usize {
        Self::checked_len(shape).unwrap_or_else(|| {
            panic!(
                "Tensor::{what}({shape:?}): more than {} elements (Tensor::try_zeros returns this \
                 as an error)",
                Self::MAX_ELEMENTS
            )
        })
    }

    /// A tensor of zeros; a shape whose element count overflows or exceeds
    /// [`Tensor::MAX_ELEMENTS`] is [`Error::Shape`], not a panic or a huge allocation.
    pub fn try_zeros(shape: &[usize]) -> Result<Self> {
        let n = Self::checked_len(shape).ok_or_else(|| Error::Shape {
            context: format!("Tensor::try_zeros: more than {} elements", Self::MAX_ELEMENTS),
            expected: vec![Self::MAX_ELEMENTS],
            got: shape.to_vec(),
        })?;
        Ok(Self { shape: shape.to_vec(), data: vec![0.0; n] })
    }

    /// A tensor with every element `value`.
    ///
    /// # Panics
    /// As [`Tensor::zeros`].
    pub fn full(shape: &[usize], value: f32) -> Self {
        Self { shape: shape.to_vec(), data: vec![value; Self::len_or_panic("full", shape)] }
    }

    /// A tensor from data in row-major order; the length must match the shape.
    pub fn from_vec(shape: &[usize], data: Vec<f32>) -> Result<Self> {
        let n = Self::checked_len(shape).unwrap_or(usize::MAX);
        if n != data.len() {
            return Err(Error::Shape {
                context: "Tensor::from_vec (element count)".into(),
                expected: vec![n],
                got: vec![data.len()],
            });
        }
        Ok(Self { shape: shape.to_vec(), data })
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The elements in row-major order.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The elements, mutably.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the tensor, returning its elements.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// Size of the first (batch) dimension; 1 for a scalar.
    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(1)
    }

    /// Elements per row (product of all dimensions but the first).
    pub fn cols(&self) -> usize {
        self.shape.iter().skip(1).product()
    }

    /// The same data with another shape of equal element count.
    pub fn reshape(mut self, shape: &[usize]) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != self.data.len() {
            return Err(Error::Shape {
                context: "Tensor::reshape".into(),
                expected: shape.to_vec(),
                got: self.shape,
            });
        }
        self.shape = shape.to_vec();
        Ok(self)
    }

    /// Row `i` as a slice.
    pub fn row(&self, i: usize) -> &[f32] {
        let c = self.cols();
        &self.data[i * c..(i + 1) * c]
    }

    /// Sets every element to zero, keeping the shape.
    pub fn fill_zero(&mut self) {
        self.data.iter_mut().for_each(|x| *x = 0.0);
    }

    /// Adds `other` element-wise (same number of elements).
    pub fn add_assign(&mut self, other: &Tensor) {
        debug_assert_eq!(self.numel(), other.numel());
        self.data.iter_mut().zip(&other.data).for_each(|(a, b)| *a += b);
    }

    /// True when every element is finite.
    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|x| x.is_finite())
    }

    /// Concatenates 2-D tensors with equal row counts along the columns.
    pub fn concat_cols(parts: &[&Tensor]) -> Result<Self> {
        let rows = parts.first().map(|t| t.rows()).unwrap_or(0);
        for p in parts {
            if p.rows() != rows {
                return Err(Error::Shape {
                    context: "Tensor::concat_cols (rows)".into(),
                    expected: vec![rows],
                    got: vec![p.rows()],
                });
            }
        }
        let cols: usize = parts.iter().map(|p| p.cols()).sum();
        let mut data = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            for p in parts {
                data.extend_from_slice(p.row(r));
            }
        }
        Ok(Self { shape: vec![rows, cols], data })
    }

    /// Splits a 2-D tensor's columns into consecutive blocks of the given widths.
    pub fn split_cols(&self, widths: &[usize]) -> Result<Vec<Tensor>> {
        let total: usize = widths.iter().sum();
        crate::error::check_shape(
            "Tensor::split_cols",
            &[self.rows(), total],
            &[self.rows(), self.cols()],
        )?;
        let mut out: Vec<Tensor> =
            widths.iter().map(|w| Tensor::zeros(&[self.rows(), *w])).collect();
        for r in 0..self.rows() {
            let row = self.row(r);
            let mut at = 0;
            for (o, w) in out.iter_mut().zip(widths) {
                o.data[r * w..(r + 1) * w].copy_from_slice(&row[at..at + w]);
                at += w;
            }
        }
        Ok(out)
    }
}
