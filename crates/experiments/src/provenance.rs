//! Provenance gathered once per run invocation: code commit and versions.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};

/// `git rev-parse HEAD` run in `dir` (the config's directory), with `-dirty` when tracked
/// files differ from it; `unknown` outside a repository or without git.
///
/// Changes under `outputs` (the experiment's own output directory: its manifest, records and
/// locks, rewritten by the run itself and by concurrent shards) do not make the tree dirty; a
/// path outside the repository is ignored.
pub fn git_commit(dir: &Path, outputs: &[&Path]) -> String {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .current_dir(dir)
            .stderr(Stdio::null())
            .output()
            .ok()
            .filter(|out| out.status.success())
            .map(|out| String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let Some(commit) = git(&["rev-parse", "HEAD"]) else {
        return "unknown".into();
    };
    let top =
        git(&["rev-parse", "--show-toplevel"]).and_then(|t| Path::new(&t).canonicalize().ok());
    let excludes: Vec<String> = outputs
        .iter()
        .filter_map(|o| o.canonicalize().ok())
        .filter(|o| top.as_ref().is_some_and(|t| o.starts_with(t)))
        .map(|o| format!(":(exclude){}", o.display()))
        .collect();
    let clean = Command::new("git")
        .args(["diff", "--quiet", "HEAD", "--"])
        .args(&excludes)
        .current_dir(dir)
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(true);
    if clean {
        commit
    } else {
        format!("{commit}-dirty")
    }
}

/// This crate's version plus what the runner reports.
pub fn versions(runner: BTreeMap<String, String>) -> BTreeMap<String, String> {
    let mut v = runner;
    v.insert("experiments".into(), env!("CARGO_PKG_VERSION").into());
    v
}
