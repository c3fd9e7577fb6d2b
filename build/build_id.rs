//! The build id the `pbs` binary records as `versions.pbs_build`: the commit it was built from,
//! and a hash of the uncommitted changes to the files it is built from.
//!
//! Shared by the package's build script (`build.rs`) and its test (`tests/build_id.rs`), which
//! include this file with `#[path]`: a build script cannot use the crates it builds.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The paths, relative to the checkout's root, whose contents make the `pbs` binary: its
/// sources, the workspace crates, the manifests and the lock file. Changes elsewhere (docs,
/// results, the Python models) do not change the binary and do not mark it dirty; a record's
/// `provenance.commit` covers them.
pub const CODE_PATHS: [&str; 6] = [
    "src",
    "crates",
    "build",
    "build.rs",
    "Cargo.toml",
    "Cargo.lock",
];

/// Hex digits of the changes' hash (`<sha>-dirty-<hex>`), as in `provenance.commit`.
pub const HASH_HEX: usize = 12;

/// The build id of the checkout at `root`:
/// - `<sha>` (`git rev-parse HEAD`) when no file under [`CODE_PATHS`] differs from HEAD and none
///   is untracked (ignored files, such as `target/`, do not count);
/// - `<sha>-dirty-<hash>` otherwise: `<hash>` is the first [`HASH_HEX`] hex digits of git's
///   object hash of `git diff --binary HEAD` over those paths followed by each untracked file's
///   name and contents, so the same changes give the same id;
/// - `<sha>-dirty-unknown` when git names the commit but cannot list the changes;
/// - `unknown` outside a repository or without git.
pub fn build_id(root: &Path) -> String {
    let Some(commit) = git(root, &["rev-parse", "HEAD"]).map(|o| text(&o)) else {
        return "unknown".into();
    };
    match changes(root) {
        Some(changes) if changes.is_empty() => commit,
        Some(changes) => match hash_object(root, &changes) {
            Some(hash) => format!("{commit}-dirty-{}", &hash[..HASH_HEX]),
            None => format!("{commit}-dirty-unknown"),
        },
        None => format!("{commit}-dirty-unknown"),
    }
}

/// The files whose change must re-run the build script: [`CODE_PATHS`] (cargo watches a
/// directory's files recursively) and git's HEAD, branch ref and index, which a commit or a
/// checkout moves (asked from git, so a linked worktree's own ones are named).
pub fn watched_paths(root: &Path) -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = CODE_PATHS.iter().map(|p| root.join(p)).collect();
    let mut git_path = |name: &str| {
        if let Some(p) = git(root, &["rev-parse", "--git-path", name]) {
            paths.push(root.join(text(&p)));
        }
    };
    git_path("HEAD");
    git_path("index");
    if let Some(branch) = git(root, &["symbolic-ref", "-q", "HEAD"]) {
        git_path(&text(&branch));
    }
    paths
}

/// The diff of [`CODE_PATHS`] against HEAD and the untracked files there, as the bytes to hash;
/// empty for a clean tree; `None` when git fails.
fn changes(root: &Path) -> Option<Vec<u8>> {
    let diff = [
        "diff",
        "HEAD",
        "--binary",
        "--full-index",
        "--no-color",
        "--no-ext-diff",
        "--no-textconv",
        "--no-renames",
        "--src-prefix=a/",
        "--dst-prefix=b/",
        "--",
    ];
    let mut bytes = git(root, &[&diff[..], &CODE_PATHS].concat())?;
    let ls = ["ls-files", "-z", "--others", "--exclude-standard", "--"];
    let untracked = git(root, &[&ls[..], &CODE_PATHS].concat())?;
    for name in untracked.split(|&b| b == 0).filter(|n| !n.is_empty()) {
        bytes.extend_from_slice(b"\0untracked\0");
        bytes.extend_from_slice(name);
        bytes.push(0);
        let name = String::from_utf8_lossy(name);
        bytes.extend(std::fs::read(root.join(name.as_ref())).unwrap_or_default());
    }
    Some(bytes)
}

/// Git's object hash of `bytes` (`git hash-object --stdin`): no hashing crate in the build.
fn hash_object(root: &Path, bytes: &[u8]) -> Option<String> {
    let mut child = Command::new("git")
        .args(["hash-object", "--stdin"])
        .current_dir(root)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .ok()?;
    child.stdin.take()?.write_all(bytes).ok()?;
    let out = child.wait_with_output().ok()?;
    let hash = text(&out.stdout);
    (out.status.success() && hash.len() >= HASH_HEX).then_some(hash)
}

fn git(dir: &Path, args: &[&str]) -> Option<Vec<u8>> {
    let out = Command::new("git")
        .args(args)
        .current_dir(dir)
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status.success().then_some(out.stdout)
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).trim().to_string()
}
