//! The commit a git checkout is at and a hash of its uncommitted changes: how a record names
//! the code that made it (`provenance.commit`, in the `experiments` crate) and how the `pbs`
//! binary names the code it was built from (`versions.pbs_build`, in its build script). One
//! implementation serves both, so the same changes give the same hash wherever it is taken.
//!
//! An id is `<sha>` (`git rev-parse HEAD`) for a clean tree, `<sha>-dirty-<hash>` when tracked
//! files differ from HEAD or untracked, not ignored files exist within the paths asked about,
//! `<sha>-dirty-unknown` when git names the commit but cannot list the changes, and
//! [`UNKNOWN`] outside a repository or without git.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use sha2::{Digest, Sha256};

/// Hex digits of the changes' hash in a dirty id (`<sha>-dirty-<hex>`).
pub const HASH_HEX: usize = 12;

/// The id of code that cannot be identified (no repository, no git).
pub const UNKNOWN: &str = "unknown";

/// The id of the checkout holding `dir`, counting the changes within `pathspec` (git pathspecs,
/// relative to `dir`; `["."]` for everything): see the crate's documentation.
pub fn id(dir: &Path, pathspec: &[String]) -> String {
    match head(dir) {
        Some(commit) => dirty_id(commit, changes_hash(dir, pathspec)),
        None => UNKNOWN.into(),
    }
}

/// `commit` with what [`changes_hash`] found: `<sha>`, `<sha>-dirty-<hash>` or
/// `<sha>-dirty-unknown`.
pub fn dirty_id(commit: String, changes: Option<Option<String>>) -> String {
    match changes {
        Some(None) => commit,
        Some(Some(hash)) => format!("{commit}-dirty-{hash}"),
        None => format!("{commit}-dirty-unknown"),
    }
}

/// `git rev-parse HEAD` in `dir`; `None` outside a repository or without git.
pub fn head(dir: &Path) -> Option<String> {
    git(dir, &["rev-parse", "HEAD"]).map(|o| text(&o))
}

/// The root of the git checkout holding `dir`, canonical; `None` outside one.
pub fn top(dir: &Path) -> Option<PathBuf> {
    git(dir, &["rev-parse", "--show-toplevel"])
        .and_then(|t| PathBuf::from(text(&t)).canonicalize().ok())
}

/// The hash of the changes within `pathspec` (run in `dir`): `Some(None)` for none,
/// `Some(Some(hash))` otherwise, `None` when git fails. `hash` is the first [`HASH_HEX`] hex
/// digits of the sha256 of `git diff --binary HEAD` (with options that make it independent of
/// the user's diff settings) followed by each untracked, not ignored file's name and contents.
pub fn changes_hash(dir: &Path, pathspec: &[String]) -> Option<Option<String>> {
    let pathspec: Vec<&str> = pathspec.iter().map(String::as_str).collect();
    let diff_args = [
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
    let diff = git(dir, &[&diff_args[..], &pathspec].concat())?;
    let ls_args = ["ls-files", "-z", "--others", "--exclude-standard", "--"];
    let untracked = git(dir, &[&ls_args[..], &pathspec].concat())?;
    let untracked: Vec<&[u8]> = untracked
        .split(|&b| b == 0)
        .filter(|n| !n.is_empty())
        .collect();
    if diff.is_empty() && untracked.is_empty() {
        return Some(None);
    }
    let mut h = Sha256::new();
    h.update(&diff);
    for name in untracked {
        h.update(b"\0untracked\0");
        h.update(name);
        h.update(b"\0");
        hash_file(&mut h, &dir.join(path_of(name)));
    }
    let digest = h.finalize();
    Some(Some(
        digest[..HASH_HEX / 2]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect(),
    ))
}

/// The paths (relative to `dir`) of the tracked files that differ from HEAD and of the
/// untracked, not ignored files, within `pathspec`.
pub fn changed_names(dir: &Path, pathspec: &[String]) -> Option<Vec<PathBuf>> {
    let pathspec: Vec<&str> = pathspec.iter().map(String::as_str).collect();
    let diff = ["diff", "HEAD", "--name-only", "-z", "--no-renames", "--"];
    let ls = ["ls-files", "-z", "--others", "--exclude-standard", "--"];
    let mut names = git(dir, &[&diff[..], &pathspec].concat())?;
    names.push(0);
    names.extend(git(dir, &[&ls[..], &pathspec].concat())?);
    Some(
        names
            .split(|&b| b == 0)
            .filter(|n| !n.is_empty())
            .map(path_of)
            .collect(),
    )
}

/// Feeds a file's contents (a symlink's target path) and length to `h`; unreadable files
/// count by name only.
fn hash_file(h: &mut Sha256, path: &Path) {
    if let Ok(target) = std::fs::read_link(path) {
        h.update(b"symlink\0");
        h.update(target.to_string_lossy().as_bytes());
        return;
    }
    let Ok(mut f) = std::fs::File::open(path) else {
        h.update(b"unreadable");
        return;
    };
    let mut buf = vec![0u8; 1 << 16];
    let mut len: u64 = 0;
    loop {
        match f.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                h.update(&buf[..n]);
                len += n as u64;
            }
            Err(_) => {
                h.update(b"unreadable");
                break;
            }
        }
    }
    h.update(len.to_le_bytes());
}

#[cfg(unix)]
fn path_of(name: &[u8]) -> PathBuf {
    use std::os::unix::ffi::OsStrExt;
    PathBuf::from(std::ffi::OsStr::from_bytes(name))
}

#[cfg(not(unix))]
fn path_of(name: &[u8]) -> PathBuf {
    PathBuf::from(String::from_utf8_lossy(name).into_owned())
}

/// Stdout of a successful `git args` run in `dir`.
pub fn git(dir: &Path, args: &[&str]) -> Option<Vec<u8>> {
    Command::new("git")
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()
        .filter(|out| out.status.success())
        .map(|out| out.stdout)
}

/// `bytes` as text, trimmed (git's one-line answers).
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).trim().to_string()
}
