//! Build script: bake an rpath to libtorch into this crate's own test and example binaries.
//!
//! torch-sys (`links = "tch"`) prints `cargo:libtorch_lib=DIR`; a crate that depends on
//! torch-sys directly receives it here as `DEP_TCH_LIBTORCH_LIB`. Without the rpath a built
//! binary fails at start with "libtorch_cpu.so: cannot open shared object file" unless
//! LD_LIBRARY_PATH is set. `cargo:rustc-link-arg` applies only to binaries of THIS package
//! (tests, examples, benches); a dependent package (the root `proood` binary) needs the same
//! lines in its own build script, with torch-sys as its own direct dependency.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
