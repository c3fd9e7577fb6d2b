//! Provenance gathered once per run invocation: code commit and versions.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use sha2::{Digest, Sha256};

/// Hex digits of the change hash in a dirty commit (`<sha>-dirty-<hex>`).
pub const DIRTY_HASH_HEX: usize = 12;

/// The code a run used, for its records: the commit of the checkout holding `dir` (the
/// config's directory).
///
/// - `<sha>` (`git rev-parse HEAD`) when the tree is clean;
/// - `<sha>-dirty-<hash>` when tracked files differ from HEAD or untracked, not ignored files
///   exist: `<hash>` is the first [`DIRTY_HASH_HEX`] hex digits of the sha256 of
///   `git diff --binary HEAD` followed by each untracked file's name and contents, so the same
///   changes give the same hash and different changes a different one;
/// - `<sha>-dirty-unknown` when git names the commit but cannot list the changes;
/// - `unknown` outside a repository or without git.
///
/// Changes under `outputs` (the experiment's own output directory: its manifest, records and
/// locks, rewritten by the run itself and by concurrent shards) neither make the tree dirty nor
/// enter the hash; a path outside the repository is ignored. Neither do changes inside any
/// other experiment's output directory in the checkout (a directory holding a `manifest.json`
/// file and a `records` folder, as `pbs run` writes them): records are results, not code, so
/// running one experiment after another from a checkout does not mark the second's records
/// dirty with the first's uncommitted ones.
pub fn git_commit(dir: &Path, outputs: &[&Path]) -> String {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let Some(commit) = git(dir, &["rev-parse", "HEAD"]).map(|o| text(&o)) else {
        return "unknown".into();
    };
    match changes_hash(dir, outputs) {
        Some(None) => commit,
        Some(Some(hash)) => format!("{commit}-dirty-{hash}"),
        None => format!("{commit}-dirty-unknown"),
    }
}

/// `path` relative to the root of the git checkout that holds it, so that a manifest names the
/// config and the models the same way wherever the run was started from (`pbs run
/// experiments/x.toml` from the root and `pbs run x.toml` from `experiments/` both give
/// `experiments/x.toml` and `models/...`); `path` as given outside a checkout, or where it does
/// not exist or git cannot tell.
pub fn checkout_path(path: &Path) -> PathBuf {
    let relative = || {
        let abs = path.canonicalize().ok()?;
        let dir = if abs.is_dir() {
            abs.as_path()
        } else {
            abs.parent()?
        };
        let top = checkout_top(dir)?;
        abs.strip_prefix(&top).ok().map(Path::to_path_buf)
    };
    relative().unwrap_or_else(|| path.to_path_buf())
}

/// The root of the git checkout holding `dir`, canonical; `None` outside one.
fn checkout_top(dir: &Path) -> Option<PathBuf> {
    git(dir, &["rev-parse", "--show-toplevel"])
        .and_then(|t| PathBuf::from(text(&t)).canonicalize().ok())
}

/// `None` when git fails; `Some(None)` for a clean tree, else `Some(Some(hash))`.
fn changes_hash(dir: &Path, outputs: &[&Path]) -> Option<Option<String>> {
    let top = checkout_top(dir)?;
    let mut pathspec = vec![".".to_string()];
    pathspec.extend(excludes(&top, outputs));
    let changed = changed_names(&top, &pathspec)?;
    pathspec.extend(
        output_dirs_holding(&top, &changed)
            .into_iter()
            .map(|d| format!(":(exclude,literal){}", d.display())),
    );
    let pathspec: Vec<&str> = pathspec.iter().map(String::as_str).collect();
    // Options that make the diff text independent of the user's diff settings.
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
    let diff = git(&top, &[&diff_args[..], &pathspec].concat())?;
    let ls_args = ["ls-files", "-z", "--others", "--exclude-standard", "--"];
    let untracked = git(&top, &[&ls_args[..], &pathspec].concat())?;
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
        hash_file(&mut h, &top.join(path_of(name)));
    }
    let digest = h.finalize();
    Some(Some(
        digest[..DIRTY_HASH_HEX / 2]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect(),
    ))
}

/// The paths (relative to `top`) of the tracked files that differ from HEAD and of the
/// untracked, not ignored files, within `pathspec`.
fn changed_names(top: &Path, pathspec: &[String]) -> Option<Vec<PathBuf>> {
    let pathspec: Vec<&str> = pathspec.iter().map(String::as_str).collect();
    let diff = ["diff", "HEAD", "--name-only", "-z", "--no-renames", "--"];
    let ls = ["ls-files", "-z", "--others", "--exclude-standard", "--"];
    let mut names = git(top, &[&diff[..], &pathspec].concat())?;
    names.push(0);
    names.extend(git(top, &[&ls[..], &pathspec].concat())?);
    Some(
        names
            .split(|&b| b == 0)
            .filter(|n| !n.is_empty())
            .map(path_of)
            .collect(),
    )
}

/// The experiment output directories (relative to `top`, never `top` itself) that hold any of
/// `names`: each name's nearest enclosing directory with a `manifest.json` file and a `records`
/// folder.
fn output_dirs_holding(top: &Path, names: &[PathBuf]) -> std::collections::BTreeSet<PathBuf> {
    let is_output = |d: &Path| {
        let abs = top.join(d);
        abs.join("manifest.json").is_file() && abs.join("records").is_dir()
    };
    names
        .iter()
        .filter_map(|n| {
            n.ancestors()
                .skip(1)
                .filter(|d| !d.as_os_str().is_empty())
                .find(|d| is_output(d))
                .map(Path::to_path_buf)
        })
        .collect()
}

/// `:(exclude)` pathspecs (relative to `top`, no wildcards) of the outputs inside the repository.
fn excludes(top: &Path, outputs: &[&Path]) -> Vec<String> {
    outputs
        .iter()
        .filter_map(|o| o.canonicalize().ok())
        .filter_map(|o| {
            let rel = o.strip_prefix(top).ok()?;
            let rel = if rel.as_os_str().is_empty() {
                ".".to_string()
            } else {
                rel.display().to_string()
            };
            Some(format!(":(exclude,literal){rel}"))
        })
        .collect()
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
fn git(dir: &Path, args: &[&str]) -> Option<Vec<u8>> {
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

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).trim().to_string()
}

/// The value recorded for a version that cannot be known.
pub const UNKNOWN: &str = "unknown";

/// This crate's version plus what the runner reports. `pbs_build` (the commit the `pbs`
/// binary was built from) is always present: a runner that does not report it (the synthetic
/// runner, tests) or reports it empty gets [`UNKNOWN`]; so does any other empty version.
pub fn versions(runner: BTreeMap<String, String>) -> BTreeMap<String, String> {
    let mut v = runner;
    v.insert("experiments".into(), env!("CARGO_PKG_VERSION").into());
    v.entry("pbs_build".into()).or_default();
    for value in v.values_mut() {
        if value.trim().is_empty() {
            *value = UNKNOWN.into();
        }
    }
    v
}
