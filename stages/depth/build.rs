//! Build script: bake an rpath to libtorch into this crate's example binary (`stereo_eval`),
//! as `crates/config/build.rs` does for its tests: torch-sys, a direct dependency, passes
//! its library folder as `DEP_TCH_LIBTORCH_LIB`.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
