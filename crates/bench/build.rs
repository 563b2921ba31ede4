//! Build script: bake an rpath to libtorch into this crate's own test and bench binaries
//! (torch-sys, a direct dependency, passes its library directory as `DEP_TCH_LIBTORCH_LIB`;
//! see crates/model/build.rs for why a dependent package needs this itself).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
