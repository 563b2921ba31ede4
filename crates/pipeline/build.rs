//! Build script: bake an rpath to libtorch into this crate's test binaries, so they run
//! without LD_LIBRARY_PATH (see crates/model/build.rs; torch-sys, a direct dependency, passes
//! its library directory as `DEP_TCH_LIBTORCH_LIB`).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
