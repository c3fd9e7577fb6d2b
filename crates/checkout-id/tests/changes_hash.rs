//! The id of a checkout against git itself and the documented hash: `git rev-parse HEAD` for a
//! clean tree, and for a dirty one the sha256 (computed here) of git's own
//! `diff --binary HEAD` output followed by each untracked file's name, contents and length.
//! The layout is pinned: records already carry hashes made by it.

use std::fs;
use std::path::Path;
use std::process::Command;

use checkout_id::{changed_names, id, HASH_HEX, UNKNOWN};
use sha2::{Digest, Sha256};

fn git(dir: &Path, args: &[&str]) -> Vec<u8> {
    let out = Command::new("git")
        .args([
            "-c",
            "user.name=t",
            "-c",
            "user.email=t@t",
            "-c",
            "commit.gpgsign=false",
        ])
        .args(args)
        .current_dir(dir)
        .output()
        .expect("git runs");
    assert!(
        out.status.success(),
        "git {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn hex12(digest: &[u8]) -> String {
    digest[..HASH_HEX / 2]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn the_hash_is_sha256_of_the_diff_then_each_untracked_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    git(d, &["init", "-q"]);
    fs::write(d.join("a.txt"), "one\n").unwrap();
    fs::write(d.join(".gitignore"), "*.log\n").unwrap();
    git(d, &["add", "."]);
    git(d, &["commit", "-q", "-m", "init"]);
    let head = String::from_utf8(git(d, &["rev-parse", "HEAD"]))
        .unwrap()
        .trim()
        .to_string();
    let all = [".".to_string()];
    assert_eq!(id(d, &all), head, "clean");
    fs::write(d.join("x.log"), "ignored\n").unwrap();
    assert_eq!(id(d, &all), head, "an ignored file is no change");

    fs::write(d.join("a.txt"), "two\n").unwrap();
    fs::write(d.join("new.txt"), "new contents\n").unwrap();
    let diff = git(
        d,
        &[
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
        ],
    );
    let mut h = Sha256::new();
    h.update(&diff);
    h.update(b"\0untracked\0new.txt\0");
    h.update(b"new contents\n");
    h.update(13u64.to_le_bytes());
    assert_eq!(
        id(d, &all),
        format!("{head}-dirty-{}", hex12(&h.finalize()))
    );

    let mut names = changed_names(d, &all).unwrap();
    names.sort();
    assert_eq!(names, [Path::new("a.txt"), Path::new("new.txt")]);
    // A pathspec limits what counts: only a.txt's change, no untracked file.
    let only_a = [":(literal)a.txt".to_string()];
    assert_eq!(
        id(d, &only_a),
        format!("{head}-dirty-{}", hex12(&Sha256::digest(&diff)))
    );
}

#[test]
fn outside_a_repository_the_id_is_unknown() {
    let dir = tempfile::tempdir().expect("temp dir");
    if checkout_id::head(dir.path()).is_some() {
        return; // the temporary directory lies inside a repository here
    }
    assert_eq!(id(dir.path(), &[".".to_string()]), UNKNOWN);
}
