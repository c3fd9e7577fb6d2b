//! Embeds the build id of the `pbs` binary into its records' provenance (`versions.pbs_build`):
//! the commit it was built from, with a hash of any uncommitted changes to its code
//! (`build/build_id.rs`, with the `checkout-id` crate that also names a record's code). The
//! config's checkout, which `provenance.commit` names, may be another commit, or no repository
//! at all.

#[path = "build/build_id.rs"]
mod build_id;

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_else(|| ".".into()));
    println!(
        "cargo:rustc-env=PBS_BUILD_COMMIT={}",
        build_id::build_id(&root)
    );
    for path in build_id::watched_paths(&root) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}
