//! Why `linalg.rs` does not use nalgebra's `gemm`: for small matrices nalgebra 0.35 falls back to
//! its own loops, and on an operand viewed with strides (a row-major matrix, or a transpose) they
//! loop over the column's storage span instead of its rows and write past the output's column.
//! Rust's debug checks catch the out-of-bounds index and abort; a release build writes out of
//! bounds silently, so the reproduction runs only in a debug build, in a child process:
//! `cargo test -p qrl-core --test nalgebra_gemm` (scripts/test runs it so).

use nalgebra::{DMatrix, DMatrixView};
use std::process::Command;

const CHILD: &str = "QRL_NALGEBRA_REPRO_CHILD";

/// C (3x4) = A B with A a row-major 3x2 (row stride 2, column stride 1) and B a row-major 2x4:
/// the products a batch of 3 makes in the network's linear layers.
fn small_row_major_product() -> DMatrix<f32> {
    let (m, k, n) = (3, 2, 4);
    let a: Vec<f32> = (0..m * k).map(|i| i as f32).collect();
    let b: Vec<f32> = (0..k * n).map(|i| i as f32).collect();
    let a = DMatrixView::from_slice_with_strides(&a, m, k, k, 1);
    let b = DMatrixView::from_slice_with_strides(&b, k, n, n, 1);
    let mut c = DMatrix::<f32>::zeros(m, n);
    c.gemm(1.0, &a, &b, 0.0);
    c
}

#[test]
#[cfg_attr(not(debug_assertions), ignore = "the index is caught only by debug checks: run without --release")]
fn nalgebra_gemm_indexes_out_of_bounds_on_a_small_strided_operand() {
    if std::env::var_os(CHILD).is_some() {
        small_row_major_product();
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let name = "nalgebra_gemm_indexes_out_of_bounds_on_a_small_strided_operand";
    let out = Command::new(exe).args(["--exact", name, "--nocapture", "--test-threads", "1"]).env(CHILD, "1").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "nalgebra's gemm ran cleanly: it may serve linalg.rs now\n{stderr}");
    assert!(stderr.contains("unsafe precondition(s) violated") && stderr.contains("get_unchecked_mut"), "{stderr}");
}
