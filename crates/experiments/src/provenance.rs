//! Provenance gathered once per run invocation: code commit and versions.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};

/// `git rev-parse HEAD` run in `dir` (the config's directory), with `-dirty` when tracked
/// files differ from it; `unknown` outside a repository or without git.
pub fn git_commit(dir: &Path) -> String {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let out = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(dir)
        .stderr(Stdio::null())
        .output();
    let Ok(out) = out else {
        return "unknown".into();
    };
    if !out.status.success() {
        return "unknown".into();
    }
    let commit = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let clean = Command::new("git")
        .args(["diff", "--quiet", "HEAD", "--"])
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
