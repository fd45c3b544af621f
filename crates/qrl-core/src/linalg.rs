//! Row-major matrix products, each on the calling thread (the layers split their work over the
//! cores: see [`crate::parallel`]).
//!
//! Every activation in the models is a row-major `[rows, cols]` slice; a transposed operand is the
//! same slice read with swapped strides, so no product copies its (large) inputs.
//!
//! On a processor with AVX-512 or AVX2 and FMA, and in the browser with WebAssembly SIMD
//! (`cfg(vector_kernel)`, set by build.rs), the products whose output width is a multiple of 16 and
//! whose inner dimension is long (every conv layer's forward product and weight gradient, and the
//! widest dense products) run on the kernel in `simd`; the rest go to matrixmultiply. The kernel
//! reads its left operand in place, with any strides (a broadcast per element, no packed copy), and
//! sums every output element in one fixed order, the same on every vector width.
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
    #[cfg(vector_kernel)]
    if !b.transposed && simd::takes(m, k, n) {
        let (rsa, csa) = a.strides();
        simd::gemm(simd::Product { m, n, k, alpha, a: a.data, rsa, csa, b: b.data, beta, c });
        return;
    }
    gemm_matrixmultiply(alpha, a, b, beta, c);
}

/// The kernel [`gemm`] runs a product of these dimensions on: "avx512", "avx2", "simd128" or "matrixmultiply".
pub fn kernel_for(m: usize, k: usize, n: usize, b_transposed: bool) -> &'static str {
    #[cfg(vector_kernel)]
    if !b_transposed && simd::takes(m, k, n) {
        return simd::UNIT;
    }
    let _ = (m, k, n, b_transposed);
    "matrixmultiply"
}

/// The vector unit the kernel runs on, "avx512", "avx2" or "simd128", or None where there is no kernel.
pub fn vector_unit() -> Option<&'static str> {
    #[cfg(vector_kernel)]
    return Some(simd::UNIT);
    #[cfg(not(vector_kernel))]
    None
}

/// Runs the FP32 peak probe (`simd::fma_probe`) for `rounds` on the calling thread and returns its
/// floating-point operations and its result, or None where there is no vector kernel.
pub fn fma_probe(rounds: usize) -> Option<(u64, f32)> {
    #[cfg(vector_kernel)]
    return Some((simd::probe_flops(rounds), simd::fma_probe(rounds)));
    #[cfg(not(vector_kernel))]
    {
        let _ = rounds;
        None
    }
}

/// The same product on matrixmultiply alone, whatever the processor (`train bench gemm` compares).
pub fn gemm_matrixmultiply(alpha: f32, a: Operand, b: Operand, beta: f32, c: &mut [f32]) {
    let ((m, k), (k2, n)) = (a.shape(), b.shape());
    assert_eq!(k, k2, "gemm: inner dimensions differ");
    assert_eq!(c.len(), m * n, "gemm: output has the wrong size");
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

/// `c = alpha * a b + beta * c` on the processor's widest vectors, AVX-512 or AVX2 with FMA, or
/// WebAssembly's 128-bit SIMD in the browser: register tiles of several rows by a few vectors of
/// columns, the inner dimension in blocks of 256 so that a block of `b` stays in the L1 cache while
/// the tiles of `a` beside it stream past.
///
/// Every output element is summed in the same order on every width (a multiply-add per inner
/// index, block by block; [`in_kernel_order`] writes it out), so AVX-512 and AVX2 give the same
/// bits: a run repeats itself on either. WebAssembly SIMD has no fused multiply-add (relaxed SIMD
/// has one, but not in every browser), so there each multiply-add rounds twice ([`FUSED`]).
#[cfg(vector_kernel)]
pub mod simd {
    #[cfg(target_arch = "x86_64")]
    use std::arch::x86_64::*;

    const KC: usize = 256;

    /// Whether [`gemm`] takes a product of these dimensions. A short inner dimension (the input
    /// gradients, `k` = output channels) makes the product a stream of stores, which
    /// matrixmultiply's packed layout writes faster.
    pub fn takes(m: usize, k: usize, n: usize) -> bool {
        n.is_multiple_of(16) && m > 0 && k >= 128 && n > 0
    }

    /// The name of the vector unit the kernel runs on.
    pub const UNIT: &str = if cfg!(target_arch = "wasm32") {
        "simd128"
    } else if cfg!(target_feature = "avx512f") {
        "avx512"
    } else {
        "avx2"
    };

    /// Whether a multiply-add rounds once (x86's FMA) or twice (WebAssembly SIMD).
    pub const FUSED: bool = cfg!(target_arch = "x86_64");

    /// One vector register of `LANES` floats, and the few operations the kernel needs, on one
    /// width's intrinsics. Each is unsafe as the intrinsics are: it needs the instructions of its
    /// width (AVX-512F, AVX2 and FMA, or WebAssembly SIMD), which the build's target features
    /// guarantee wherever this module is compiled (`cfg(vector_kernel)`).
    #[derive(Clone, Copy)]
    struct V(Register);

    macro_rules! vector_ops {
        ($register:ty, $lanes:literal, $zero:path, $splat:path, $load:path, $store:path, $mul_add:path, $mul:path) => {
            type Register = $register;
            impl V {
                const LANES: usize = $lanes;
                /// # Safety
                /// The processor has the vector unit of [`V`].
                #[inline(always)]
                unsafe fn zero() -> Self {
                    Self($zero())
                }
                /// # Safety
                /// The processor has the vector unit of [`V`].
                #[inline(always)]
                unsafe fn splat(x: f32) -> Self {
                    Self($splat(x))
                }
                /// # Safety
                /// The processor has the vector unit of [`V`], and `LANES` floats at `p` are
                /// readable (no alignment needed).
                #[inline(always)]
                unsafe fn load(p: *const f32) -> Self {
                    Self($load(p))
                }
                /// # Safety
                /// The processor has the vector unit of [`V`], and `LANES` floats at `p` are
                /// writable (no alignment needed).
                #[inline(always)]
                unsafe fn store(self, p: *mut f32) {
                    $store(p, self.0)
                }
                /// self * b + c, rounded once where [`FUSED`].
                ///
                /// # Safety
                /// The processor has the vector unit of [`V`].
                #[inline(always)]
                unsafe fn mul_add(self, b: Self, c: Self) -> Self {
                    Self($mul_add(self.0, b.0, c.0))
                }
                /// # Safety
                /// The processor has the vector unit of [`V`].
                #[inline(always)]
                unsafe fn mul(self, b: Self) -> Self {
                    Self($mul(self.0, b.0))
                }
            }
        };
    }

    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    vector_ops!(__m512, 16, _mm512_setzero_ps, _mm512_set1_ps, _mm512_loadu_ps, _mm512_storeu_ps, _mm512_fmadd_ps, _mm512_mul_ps);
    #[cfg(all(target_arch = "x86_64", not(target_feature = "avx512f")))]
    vector_ops!(__m256, 8, _mm256_setzero_ps, _mm256_set1_ps, _mm256_loadu_ps, _mm256_storeu_ps, _mm256_fmadd_ps, _mm256_mul_ps);
    #[cfg(target_arch = "wasm32")]
    vector_ops!(v128, 4, wasm::zero, f32x4_splat, wasm::load, wasm::store, wasm::mul_add, f32x4_mul);

    /// WebAssembly SIMD's operations in the shapes of x86's intrinsics.
    #[cfg(target_arch = "wasm32")]
    mod wasm {
        pub use std::arch::wasm32::*;
        #[inline(always)]
        pub fn zero() -> v128 {
            f32x4_splat(0.0)
        }
        /// # Safety
        /// 16 bytes at `p` are readable (WebAssembly loads need no alignment).
        #[inline(always)]
        pub unsafe fn load(p: *const f32) -> v128 {
            v128_load(p.cast())
        }
        /// # Safety
        /// 16 bytes at `p` are writable.
        #[inline(always)]
        pub unsafe fn store(p: *mut f32, v: v128) {
            v128_store(p.cast(), v)
        }
        #[inline(always)]
        pub fn mul_add(a: v128, b: v128, c: v128) -> v128 {
            f32x4_add(f32x4_mul(a, b), c)
        }
    }
    #[cfg(target_arch = "wasm32")]
    use wasm::{f32x4_mul, f32x4_splat, v128};

    /// Independent chains of fused multiply-adds in [`fma_probe`]: enough to keep both FMA units
    /// busy through their latency (2 units x 4-5 cycles), as many as the registers hold.
    const PROBE_CHAINS: usize = if cfg!(target_feature = "avx512f") { 24 } else { 12 };

    /// Floating-point operations of one [`fma_probe`] of `rounds`.
    pub fn probe_flops(rounds: usize) -> u64 {
        (2 * V::LANES * PROBE_CHAINS * rounds) as u64
    }

    /// The processor's FP32 peak on this core, as a product at its best could reach it: `rounds`
    /// rounds of a fused multiply-add on every chain, from registers alone. Returns the chains'
    /// sum, so that the work cannot be optimised away.
    pub fn fma_probe(rounds: usize) -> f32 {
        // SAFETY: the vector unit of V exists wherever this module is compiled (`cfg(vector_kernel)`),
        // and the store writes LANES floats into a buffer of LANES.
        unsafe {
            let (scale, shift) = (V::splat(0.999_999), V::splat(1e-7));
            let mut chains = [V::splat(1.0); PROBE_CHAINS];
            for _ in 0..rounds {
                for chain in &mut chains {
                    *chain = chain.mul_add(scale, shift);
                }
            }
            let mut lanes = [0f32; 16];
            chains
                .iter()
                .map(|chain| {
                    chain.store(lanes.as_mut_ptr());
                    lanes[..V::LANES].iter().sum::<f32>()
                })
                .sum()
        }
    }

    /// Register tiles, by output width: (vectors of columns, rows). AVX-512 has 32 registers, of
    /// which up to 28 accumulate; AVX2 has 16, of which 12 do; the rest hold a row of `b` and a
    /// broadcast of `a`. On AVX-512 a tile is at most two vectors wide, so that the block of `b` a
    /// tile reads (256 rows of 32 columns, 32 KB) stays in the L1 cache; four vectors (64 KB) ran
    /// the conv2 and conv3 products at half the speed (`train bench gemm`, AMD EPYC, Zen 4). The
    /// browser compiles WebAssembly's vectors to the same 16 registers but keeps some for itself:
    /// there a tile of 8 accumulators runs the forward pass in 0.63–0.68 ms against 0.83–0.94 for
    /// AVX2's 12 (`node tests/e2e/forward.mjs`, V8 in Node and in Chromium).
    fn tile_shape(n: usize) -> (usize, usize) {
        if cfg!(target_arch = "wasm32") {
            (2, 4)
        } else if cfg!(not(target_feature = "avx512f")) {
            (2, 6)
        } else if n.is_multiple_of(32) {
            (2, 14)
        } else {
            (1, 14)
        }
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
        let (nv, mr) = tile_shape(n);
        let mut k0 = 0;
        while k0 < k {
            let kc = KC.min(k - k0);
            let beta = if k0 == 0 { beta } else { 1.0 };
            for col in (0..n).step_by(V::LANES * nv) {
                let mut i = 0;
                while i < m {
                    let height = mr.min(m - i);
                    // SAFETY: the asserts above bound every element read and written, and
                    // (height, nv) is a tile shape of `tile_shape`, which has a kernel instance.
                    unsafe {
                        let a = a.as_ptr().offset(i as isize * rsa + k0 as isize * csa);
                        let b = b.as_ptr().add(k0 * n + col);
                        let c = c.as_mut_ptr().add(i * n + col);
                        // The kernel instance for a tile of `height` x `LANES nv`.
                        macro_rules! dispatch {
                            ($nv:literal; $($r:literal)*) => {
                                match height {
                                    $($r => kernel::<$r, $nv>(kc, a, rsa, csa, b, n, c, n, alpha, beta),)*
                                    _ => unreachable!("no tile has {height} rows"),
                                }
                            };
                        }
                        #[cfg(target_feature = "avx512f")]
                        match nv {
                            2 => dispatch!(2; 1 2 3 4 5 6 7 8 9 10 11 12 13 14),
                            _ => dispatch!(1; 1 2 3 4 5 6 7 8 9 10 11 12 13 14),
                        }
                        #[cfg(not(target_feature = "avx512f"))]
                        {
                            debug_assert_eq!(nv, 2);
                            dispatch!(2; 1 2 3 4 5 6)
                        }
                    }
                    i += height;
                }
            }
            k0 += kc;
        }
    }

    /// What [`gemm`] computes for each output element of row-major `a[m, k] b[k, n]`, one scalar at
    /// a time: a multiply-add per inner index (fused where [`FUSED`]) in blocks of 256, each block's
    /// sum scaled by alpha and added to beta (then 1) times what is there. The kernel's tests hold
    /// it to these bits, natively and in the browser.
    pub fn in_kernel_order(alpha: f32, a: &[f32], (m, k): (usize, usize), b: &[f32], n: usize, beta: f32, c: &mut [f32]) {
        let mul_add = |x: f32, y: f32, z: f32| if FUSED { x.mul_add(y, z) } else { x * y + z };
        for i in 0..m {
            for j in 0..n {
                for (block, k0) in (0..k).step_by(KC).enumerate() {
                    let mut sum = 0.0f32;
                    for p in k0..k.min(k0 + KC) {
                        sum = mul_add(a[i * k + p], b[p * n + j], sum);
                    }
                    let beta = if block == 0 { beta } else { 1.0 };
                    let scaled = alpha * sum;
                    c[i * n + j] = if beta == 0.0 { scaled } else { mul_add(beta, c[i * n + j], scaled) };
                }
            }
        }
    }

    /// `$body` once for each `$index` of the list below that is under `$bound`, written out rather
    /// than looped: with every index a constant, the accumulators stay in registers at any
    /// optimisation level, even in the browser's size-optimised build, where the compiler unrolls no loop.
    macro_rules! unrolled {
        ($index:ident < $bound:expr; $body:block) => {
            unrolled!(@each $index < $bound; $body; 0 1 2 3 4 5 6 7 8 9 10 11 12 13)
        };
        (@each $index:ident < $bound:expr; $body:block; $($n:literal)*) => {
            $({
                let $index: usize = $n;
                if $index < $bound $body
            })*
        };
    }

    /// c[R, LANES NV] = alpha * a[R, kc] b[kc, LANES NV] + beta * c, the accumulators in registers
    /// (at most 14 rows of 2 vectors).
    ///
    /// # Safety
    ///
    /// `a.offset(r * rsa + p * csa)` must be readable for every row r < R and inner index
    /// p < kc, `b.add(p * ldb + j)` readable and `c.add(r * ldc + j)` readable and writable for
    /// every column j < LANES NV, and the processor must have the vector unit of [`V`].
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
        const { assert!(R <= 14 && NV <= 2) };
        let mut acc = [[V::zero(); NV]; R];
        let (mut a, mut b) = (a, b);
        for _ in 0..kc {
            let mut bv = [V::zero(); NV];
            unrolled!(v < NV; {
                bv[v] = V::load(b.add(V::LANES * v));
            });
            unrolled!(r < R; {
                let x = V::splat(*a.offset(r as isize * rsa));
                unrolled!(v < NV; {
                    acc[r][v] = x.mul_add(bv[v], acc[r][v]);
                });
            });
            a = a.offset(csa);
            b = b.add(ldb);
        }
        let alpha = V::splat(alpha);
        unrolled!(r < R; {
            unrolled!(v < NV; {
                let out = c.add(r * ldc + V::LANES * v);
                let scaled = alpha.mul(acc[r][v]);
                let value = if beta == 0.0 { scaled } else { V::splat(beta).mul_add(V::load(out), scaled) };
                value.store(out);
            });
        });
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
        // The last six take the vector kernel where there is one (with b as stored): output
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
        #[cfg(vector_kernel)]
        assert!(shapes[4..].iter().all(|&(m, k, n)| simd::takes(m, k, n)));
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

    #[test]
    #[cfg(vector_kernel)]
    fn the_vector_kernel_gives_the_same_bits_as_its_order_written_out() {
        let mut rng = crate::rng::Rng::seed(2);
        // The conv products of the paper's stack, one piece each (see Conv2d::products), and tiles cut short.
        for (m, k, n) in [(400, 256, 32), (256, 400, 32), (243, 512, 64), (512, 243, 64), (196, 576, 64), (13, 700, 16), (7, 129, 48)] {
            assert!(simd::takes(m, k, n));
            let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let at = transpose(&a, m, k);
            let start: Vec<f32> = (0..m * n).map(|_| rng.normal() as f32).collect();
            for (alpha, beta) in [(1.0, 0.0), (0.5, 0.75)] {
                let mut expected = start.clone();
                simd::in_kernel_order(alpha, &a, (m, k), &b, n, beta, &mut expected);
                for (case, oa) in [Operand::new(&a, m, k), Operand::new(&at, k, m).t()].into_iter().enumerate() {
                    let mut c = start.clone();
                    gemm(alpha, oa, Operand::new(&b, k, n), beta, &mut c);
                    let differ = c.iter().zip(&expected).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                    assert_eq!(differ, 0, "({m}, {k}, {n}) alpha {alpha} beta {beta} case {case} on {}", simd::UNIT);
                }
            }
        }
    }
}
