//! Row-major matrix products, each on the calling thread (the layers split their work over the
//! cores: see [`crate::parallel`]).
//!
//! Every activation in the models is a row-major `[rows, cols]` slice; a transposed operand is the
//! same slice read with swapped strides, so no product copies its (large) inputs.
//!
//! Natively on a processor with AVX-512, the products whose output width is a multiple of 16 and
//! whose inner dimension is long (every conv layer's forward product and weight gradient, and the
//! widest dense products) run on the kernel in `avx512`; the rest, and all of the browser's
//! products, go to matrixmultiply. The kernel reads its left operand in place, with any strides
//! (a broadcast per element, no packed copy), and sums every output element in one fixed order.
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
    // The kernel reads op(b) row by row, so a transposed right operand goes to matrixmultiply
    // (the conv layers hand their input gradients W^T already transposed).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    if !b.transposed && avx512::takes(m, k, n) {
        let (rsa, csa) = a.strides();
        avx512::gemm(avx512::Product { m, n, k, alpha, a: a.data, rsa, csa, b: b.data, beta, c });
        return;
    }
    let ((rsa, csa), (rsb, csb)) = (a.strides(), b.strides());
    // SAFETY: Operand::new checked that each slice holds its rows x cols elements, the strides
    // address exactly those, and `c` holds m x n elements written with strides (n, 1).
    unsafe {
        matrixmultiply::sgemm(m, k, n, alpha, a.data.as_ptr(), rsa, csa, b.data.as_ptr(), rsb, csb, beta, c.as_mut_ptr(), n as isize, 1);
    }
}

/// The row-major transpose of a row-major `rows x cols` matrix.
pub fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; a.len()];
    for i in 0..rows {
        for j in 0..cols {
            t[j * rows + i] = a[i * cols + j];
        }
    }
    t
}

/// `c = alpha * a b + beta * c` on AVX-512: register tiles of up to 14 rows by 32 columns (or 7 by
/// 64), the inner dimension in blocks of 256 so that a block of `b` stays in the L1 cache while
/// the tiles of `a` beside it stream past.
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
pub mod avx512 {
    use std::arch::x86_64::*;

    const KC: usize = 256;

    /// Whether [`gemm`] takes a product of these dimensions. A short inner dimension (the input
    /// gradients, `k` = output channels) makes the product a stream of stores, which
    /// matrixmultiply's packed layout writes faster.
    pub fn takes(m: usize, k: usize, n: usize) -> bool {
        n.is_multiple_of(16) && m > 0 && k >= 128 && n > 0
    }

    /// `c[m, n] = alpha * A b + beta * c`: A's element (i, p) is `a[i * rsa + p * csa]`, `b` is
    /// row-major `[k, n]`, `c` row-major `[m, n]`.
    pub struct Product<'a> {
        pub m: usize,
        pub n: usize,
        pub k: usize,
        pub alpha: f32,
        pub a: &'a [f32],
        pub rsa: isize,
        pub csa: isize,
        pub b: &'a [f32],
        pub beta: f32,
        pub c: &'a mut [f32],
    }

    pub fn gemm(p: Product) {
        let Product { m, n, k, alpha, a, rsa, csa, b, beta, c } = p;
        assert!(takes(m, k, n));
        assert!(b.len() == k * n && c.len() == m * n);
        // Every element A reads lies in `a`: the largest offset is at (m-1, k-1) for nonnegative strides.
        assert!(rsa >= 0 && csa >= 0 && (m - 1) as isize * rsa + (k - 1) as isize * csa < a.len() as isize);
        let (nv, mr) = (vectors_per_tile(n), rows_per_tile(n));
        let mut k0 = 0;
        while k0 < k {
            let kc = KC.min(k - k0);
            let beta = if k0 == 0 { beta } else { 1.0 };
            for col in (0..n).step_by(16 * nv) {
                let mut i = 0;
                while i < m {
                    let height = mr.min(m - i);
                    // SAFETY: the asserts above bound every element read and written.
                    unsafe {
                        let a = a.as_ptr().offset(i as isize * rsa + k0 as isize * csa);
                        let b = b.as_ptr().add(k0 * n + col);
                        let c = c.as_mut_ptr().add(i * n + col);
                        tile(height, nv, kc, a, rsa, csa, b, n, c, n, alpha, beta);
                    }
                    i += height;
                }
            }
            k0 += kc;
        }
    }

    /// A tile is `rows_per_tile(n)` rows by 16 x `vectors_per_tile(n)` columns: up to 28 of the
    /// 32 vector registers accumulate, the rest hold a row of `b` and a broadcast of `a`.
    fn vectors_per_tile(n: usize) -> usize {
        if n.is_multiple_of(64) {
            4
        } else if n.is_multiple_of(32) {
            2
        } else {
            1
        }
    }
    fn rows_per_tile(n: usize) -> usize {
        28 / vectors_per_tile(n).max(2)
    }

    /// Picks the kernel instance for a tile of `rows` x `16 nv`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        rows: usize,
        nv: usize,
        kc: usize,
        a: *const f32,
        rsa: isize,
        csa: isize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        alpha: f32,
        beta: f32,
    ) {
        macro_rules! dispatch {
            ($nv:literal; $($r:literal)*) => {
                match rows {
                    $($r => kernel::<$r, $nv>(kc, a, rsa, csa, b, ldb, c, ldc, alpha, beta),)*
                    _ => unreachable!("a tile has 1 to 14 rows"),
                }
            };
        }
        match nv {
            4 => dispatch!(4; 1 2 3 4 5 6 7),
            2 => dispatch!(2; 1 2 3 4 5 6 7 8 9 10 11 12 13 14),
            _ => dispatch!(1; 1 2 3 4 5 6 7 8 9 10 11 12 13 14),
        }
    }

    /// c[R, 16 NV] = alpha * a[R, kc] b[kc, 16 NV] + beta * c, the accumulators in registers.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn kernel<const R: usize, const NV: usize>(
        kc: usize,
        a: *const f32,
        rsa: isize,
        csa: isize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        alpha: f32,
        beta: f32,
    ) {
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        let (mut a, mut b) = (a, b);
        for _ in 0..kc {
            let mut bv = [_mm512_setzero_ps(); NV];
            for (v, bv) in bv.iter_mut().enumerate() {
                *bv = _mm512_loadu_ps(b.add(16 * v));
            }
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*a.offset(r as isize * rsa));
                for v in 0..NV {
                    acc[v] = _mm512_fmadd_ps(x, bv[v], acc[v]);
                }
            }
            a = a.offset(csa);
            b = b.add(ldb);
        }
        let alpha = _mm512_set1_ps(alpha);
        for (r, acc) in acc.iter().enumerate() {
            for (v, &sum) in acc.iter().enumerate() {
                let out = c.add(r * ldc + 16 * v);
                let scaled = _mm512_mul_ps(alpha, sum);
                let value = if beta == 0.0 { scaled } else { _mm512_fmadd_ps(_mm512_set1_ps(beta), _mm512_loadu_ps(out), scaled) };
                _mm512_storeu_ps(out, value);
            }
        }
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

    #[test]
    fn every_transpose_combination_matches_the_naive_product() {
        let mut rng = crate::rng::Rng::seed(1);
        // The last six take the AVX-512 kernel where there is one (with b as stored): output
        // widths of one, two, three and four vectors, tiles cut short, several inner blocks.
        let shapes = [
            (2, 3, 4),
            (1, 16, 3),
            (37, 29, 41),
            (64, 576, 64),
            (1, 256, 32),
            (5, 140, 16),
            (29, 513, 48),
            (100, 300, 32),
            (300, 257, 64),
            (1030, 600, 96),
        ];
        #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
        assert!(shapes[4..].iter().all(|&(m, k, n)| avx512::takes(m, k, n)));
        for (m, k, n) in shapes {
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
                let mut c = vec![f32::NAN; m * n]; // beta = 0 never reads c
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
