use qrl_core::linalg::{gemm, Operand};
use std::time::Instant;
fn time(name: &str, flops: f64, mut f: impl FnMut()) {
    for _ in 0..3 { f(); }
    let mut best = f64::MAX;
    for _ in 0..15 { let t = Instant::now(); f(); best = best.min(t.elapsed().as_secs_f64()); }
    println!("{name:40} {:7.3} ms {:6.1} GFLOP/s", best * 1e3, flops / best / 1e9);
}
fn main() {
    let b = 64;
    for (name, m, k, n) in [("conv1", b * 400, 256, 32), ("conv2", b * 81, 512, 64), ("conv3", b * 49, 576, 64)] {
        let a = vec![0.5f32; m * k];
        let w = vec![0.25f32; k * n];
        let mut c = vec![0.0f32; m * n];
        let mut dw = vec![0.0f32; k * n];
        let mut dx = vec![0.0f32; m * k];
        let fl = 2.0 * (m * k * n) as f64;
        time(&format!("{name} fwd  [{m}x{k}]x[{k}x{n}]"), fl, || gemm(1.0, Operand::new(&a, m, k), Operand::new(&w, k, n), 1.0, &mut c));
        time(&format!("{name} dW   cols^T dY"), fl, || gemm(1.0, Operand::new(&a, m, k).t(), Operand::new(&c, m, n), 1.0, &mut dw));
        time(&format!("{name} dX   dY W^T"), fl, || gemm(1.0, Operand::new(&c, m, n), Operand::new(&w, k, n).t(), 0.0, &mut dx));
        time(&format!("{name} dW direct kernel"), fl, || qrl_core::linalg::avx512::gemm(qrl_core::linalg::avx512::Product { m: k, n, k: m, alpha: 1.0, a: &a, rsa: 1, csa: k as isize, b: &c, beta: 1.0, c: &mut dw }));
        // chunked forward: 1024-row blocks
        let rows = 1024;
        time(&format!("{name} fwd chunked {rows}"), fl, || {
            for (ai, ci) in a.chunks(rows * k).zip(c.chunks_mut(rows * n)) {
                let r = ai.len() / k;
                gemm(1.0, Operand::new(ai, r, k), Operand::new(&w, k, n), 1.0, ci);
            }
        });
        time(&format!("{name} dW chunked {rows}"), fl, || {
            for (ai, ci) in a.chunks(rows * k).zip(c.chunks(rows * n)) {
                let r = ai.len() / k;
                gemm(1.0, Operand::new(ai, r, k).t(), Operand::new(ci, r, n), 1.0, &mut dw);
            }
        });
        time(&format!("{name} dW^T = dY^T cols"), fl, || gemm(1.0, Operand::new(&c, m, n).t(), Operand::new(&a, m, k), 1.0, &mut dw));
    }
}
