//! Names the one condition under which `linalg::simd`, the vector kernel, exists
//! (`cfg(vector_kernel)`): an x86-64 target built with AVX-512, or with AVX2 and FMA, or a
//! WebAssembly target built with SIMD (the browser's: .cargo/config.toml turns it on).

fn main() {
    println!("cargo::rustc-check-cfg=cfg(vector_kernel)");
    println!("cargo::rerun-if-changed=build.rs");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let has = |feature: &str| features.split(',').any(|f| f == feature);
    let x86 = arch == "x86_64" && (has("avx512f") || (has("avx2") && has("fma")));
    let wasm = arch == "wasm32" && has("simd128");
    if x86 || wasm {
        println!("cargo::rustc-cfg=vector_kernel");
    }
}
