//! Build script of the `proood` binary: bake an rpath to libtorch into it, so it runs with
//! no environment set up (torch-sys, a direct dependency, passes its library directory as
//! `DEP_TCH_LIBTORCH_LIB`; see crates/model/build.rs).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
