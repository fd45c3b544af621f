//! Row-major matrix products through matrixmultiply (threaded natively, single-threaded in wasm).
//!
//! Every activation in the models is a row-major `[rows, cols]` slice; a transposed operand is the
//! same slice read with swapped strides, so no product copies its inputs.
//!
//! Why not nalgebra's `gemm`, which calls the same matrixmultiply for large matrices: for small
//! ones (any side of 5 or less, e.g. a batch of one) nalgebra 0.35 falls back to its own loops,
//! which index out of bounds on strided (transposed) views; Rust's debug checks abort on it.

/// An operand: `data` holds a row-major matrix of `rows x cols` as stored; `.t()` uses its transpose.
#[derive(Clone, Copy)]
pub struct Operand<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub transposed: bool,
}

impl<'a> Operand<'a> {
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "operand has the wrong size");
        Self { data, rows, cols, transposed: false }
    }
    pub fn t(self) -> Self {
        Self { transposed: !self.transposed, ..self }
    }
    /// Shape of op(self).
    fn shape(&self) -> (usize, usize) {
        if self.transposed {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }
    /// (row stride, column stride) of op(self) in `data`.
    fn strides(&self) -> (isize, isize) {
        if self.transposed {
            (1, self.cols as isize)
        } else {
            (self.cols as isize, 1)
        }
    }
}

/// `c = alpha * op(a) op(b) + beta * c`, with `c` row-major of shape rows(op(a)) x cols(op(b)).
/// With `beta == 0` the old contents of `c` are never read.
pub fn gemm(alpha: f32, a: Operand, b: Operand, beta: f32, c: &mut [f32]) {
    let (m, k) = a.shape();
    let (k2, n) = b.shape();
    assert_eq!(k, k2, "gemm: inner dimensions differ");
    assert_eq!(c.len(), m * n, "gemm: output has the wrong size");
    let ((rsa, csa), (rsb, csb)) = (a.strides(), b.strides());
    // SAFETY: Operand::new checked that each slice holds its rows x cols elements, the strides
    // address exactly those, and `c` holds m x n elements written with strides (n, 1).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.data.as_ptr(),
            rsa,
            csa,
            b.data.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], (m, k): (usize, usize), b: &[f32], n: usize) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        let mut t = vec![0.0; a.len()];
        for i in 0..rows {
            for j in 0..cols {
                t[j * rows + i] = a[i * cols + j];
            }
        }
        t
    }

    #[test]
    fn every_transpose_combination_matches_the_naive_product() {
        let mut rng = crate::rng::Rng::seed(1);
                for (m, k, n) in [(2, 3, 4), (1, 16, 3), (37, 29, 41), (64, 576, 64)] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let expected = naive(&a, (m, k), &b, n);
            let (at, bt) = (transpose(&a, m, k), transpose(&b, k, n));
            let cases = [
                (Operand::new(&a, m, k), Operand::new(&b, k, n)),
                (Operand::new(&at, k, m).t(), Operand::new(&b, k, n)),
                (Operand::new(&a, m, k), Operand::new(&bt, n, k).t()),
                (Operand::new(&at, k, m).t(), Operand::new(&bt, n, k).t()),
            ];
            for (case, (oa, ob)) in cases.into_iter().enumerate() {
                let mut c = vec![1.0; m * n];
                gemm(1.0, oa, ob, 0.0, &mut c);
                let err = c.iter().zip(&expected).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
                assert!(err < 1e-3, "({m}, {k}, {n}) case {case}: {err}");
            }
            // beta = 1 accumulates.
            let mut c = expected.clone();
            gemm(2.0, Operand::new(&a, m, k), Operand::new(&b, k, n), 1.0, &mut c);
            let err = c.iter().zip(&expected).map(|(x, y)| (x - 3.0 * y).abs()).fold(0.0, f32::max);
            assert!(err < 1e-3);
        }
    }
}
