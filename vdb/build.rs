//! Builds the C++ shim over the system OpenVDB and generates Rust bindings
//! for its C header with bindgen.

use std::env;
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=shim/avdb.h");
    println!("cargo:rerun-if-changed=shim/avdb.cpp");

    // One translation unit: OpenVDB's headers dominate the build time.
    cc::Build::new()
        .cpp(true)
        .file("shim/avdb.cpp")
        .include("shim")
        .include("/usr/include/Imath")
        .flag("-std=c++17")
        .flag_if_supported("-Wno-deprecated-declarations")
        .flag_if_supported("-Wno-unused-parameter")
        .opt_level(2)
        .compile("avdb_shim");

    // Debian's libopenvdb-dev does not pull its link dependencies in by itself.
    for lib in ["openvdb", "tbb", "Imath-3_1"] {
        println!("cargo:rustc-link-lib=dylib={lib}");
    }
    println!("cargo:rustc-link-lib=dylib=stdc++");

    let bindings = bindgen::Builder::default()
        .header("shim/avdb.h")
        .allowlist_function("avdb_.*")
        .allowlist_type("avdb_.*")
        .allowlist_var("AVDB_.*")
        .opaque_type("avdb_grid|avdb_metamap|avdb_file")
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
        .generate()
        .expect("bindgen could not read shim/avdb.h (is libclang-dev installed?)");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap()).join("bindings.rs");
    bindings.write_to_file(out).expect("could not write bindings.rs");
}
