//! The build id the `pbs` binary records as `versions.pbs_build`: the commit it was built from,
//! and a hash of the uncommitted changes to the files it is built from ([`checkout_id`]'s id,
//! over [`CODE_PATHS`]).
//!
//! Shared by the package's build script (`build.rs`) and its test (`tests/build_id.rs`), which
//! include this file with `#[path]`.

use std::path::{Path, PathBuf};

/// The paths, relative to the package's root, whose contents make the `pbs` binary: its
/// sources, the workspace crates, the build script, the manifest and the lock file. Changes
/// elsewhere (docs, results, the Python models) do not change the binary and do not mark it
/// dirty; a record's `provenance.commit` covers them.
pub const CODE_PATHS: [&str; 6] = [
    "src",
    "crates",
    "build",
    "build.rs",
    "Cargo.toml",
    "Cargo.lock",
];

/// The build id of the package at `root`: `<sha>`, `<sha>-dirty-<hash>` (the changes within
/// [`CODE_PATHS`], hashed as a record's commit hashes its changes), `<sha>-dirty-unknown` or
/// `unknown` ([`checkout_id`]).
pub fn build_id(root: &Path) -> String {
    let pathspec: Vec<String> = CODE_PATHS
        .iter()
        .map(|p| format!(":(literal){p}"))
        .collect();
    checkout_id::id(root, &pathspec)
}

/// The files whose change must re-run the build script: [`CODE_PATHS`] (cargo watches a
/// directory's files recursively) and git's HEAD, branch ref and index, which a commit or a
/// checkout moves (asked from git, so that a linked worktree's own ones are named).
pub fn watched_paths(root: &Path) -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = CODE_PATHS.iter().map(|p| root.join(p)).collect();
    let mut git_path = |name: &str| {
        if let Some(p) = checkout_id::git(root, &["rev-parse", "--git-path", name]) {
            paths.push(root.join(checkout_id::text(&p)));
        }
    };
    git_path("HEAD");
    git_path("index");
    if let Some(branch) = checkout_id::git(root, &["symbolic-ref", "-q", "HEAD"]) {
        git_path(&checkout_id::text(&branch));
    }
    paths
}
