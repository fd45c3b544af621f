// ale-sys builds ALE's C++ library statically but does not link the C++ runtime it needs.
fn main() {
    println!("cargo:rustc-link-lib=stdc++");
}
