//! The commit of a dirty tree carries a hash of its changes (`<sha>-dirty-<12 hex>`), on a real
//! git repository made here; `pbs_build` is never missing from the recorded versions.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::scratch;
use experiments::provenance::{git_commit, versions, DIRTY_HASH_HEX, UNKNOWN};
use sha2::{Digest, Sha256};

fn git_bytes(dir: &Path, args: &[&str]) -> Vec<u8> {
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

fn git(dir: &Path, args: &[&str]) -> String {
    String::from_utf8_lossy(&git_bytes(dir, args))
        .trim()
        .to_string()
}

/// A committed repository with `src/lib.rs`, a config dir and an output dir; returns
/// (repo, config dir, output dir, HEAD).
fn repo(name: &str) -> (PathBuf, PathBuf, PathBuf, String) {
    let repo = scratch(name);
    git(&repo, &["init", "-q"]);
    for d in ["src", "experiments", "results/exp"] {
        std::fs::create_dir_all(repo.join(d)).unwrap();
    }
    std::fs::write(repo.join("src/lib.rs"), "pub fn f() -> u32 { 1 }\n").unwrap();
    std::fs::write(repo.join("experiments/exp.toml"), "name = \"exp\"\n").unwrap();
    std::fs::write(repo.join("results/exp/manifest.json"), "{}\n").unwrap();
    std::fs::write(repo.join(".gitignore"), "*.log\n").unwrap();
    git(&repo, &["add", "."]);
    git(&repo, &["commit", "-q", "-m", "init"]);
    let head = git(&repo, &["rev-parse", "HEAD"]);
    let config = repo.join("experiments");
    let output = repo.join("results/exp");
    (repo, config, output, head)
}

/// The hash part of `<head>-dirty-<hash>`, checked to be DIRTY_HASH_HEX lowercase hex digits.
fn dirty_hash(commit: &str, head: &str) -> String {
    let hash = commit
        .strip_prefix(&format!("{head}-dirty-"))
        .unwrap_or_else(|| panic!("{commit:?} is not {head}-dirty-<hash>"));
    assert_eq!(hash.len(), DIRTY_HASH_HEX, "{commit}");
    assert!(
        hash.chars()
            .all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c)),
        "{commit}"
    );
    hash.to_string()
}

#[test]
fn clean_is_the_commit_and_a_dirty_tree_hashes_its_diff() {
    let (repo, config, output, head) = repo("provenance-dirty");
    assert_eq!(git_commit(&config, &[&output]), head, "clean tree");
    assert_eq!(head.len(), 40);

    let lib = repo.join("src/lib.rs");
    std::fs::write(&lib, "pub fn f() -> u32 { 2 }\n").unwrap();
    let a = dirty_hash(&git_commit(&config, &[&output]), &head);
    // Compared against: the documented formula, sha256 of git's own `diff --binary HEAD`
    // output (no untracked files here), computed in the test.
    let diff = git_bytes(
        &repo,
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
    assert!(!diff.is_empty());
    let expect: String = Sha256::digest(&diff)[..DIRTY_HASH_HEX / 2]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(a, expect);
    assert_eq!(
        dirty_hash(&git_commit(&config, &[&output]), &head),
        a,
        "same diff, same hash"
    );

    std::fs::write(&lib, "pub fn f() -> u32 { 3 }\n").unwrap();
    let b = dirty_hash(&git_commit(&config, &[&output]), &head);
    assert_ne!(a, b, "another diff, another hash");

    std::fs::write(&lib, "pub fn f() -> u32 { 2 }\n").unwrap();
    assert_eq!(
        dirty_hash(&git_commit(&config, &[&output]), &head),
        a,
        "the first diff again"
    );

    // The run's own outputs change neither the verdict nor the hash.
    std::fs::write(output.join("manifest.json"), "{\"rewritten\": 1}\n").unwrap();
    std::fs::write(output.join("new-records.jsonl"), "{}\n").unwrap();
    assert_eq!(dirty_hash(&git_commit(&config, &[&output]), &head), a);
    // ... unless they are not declared as outputs.
    assert_ne!(dirty_hash(&git_commit(&config, &[]), &head), a);

    // Reverting the change makes the tree clean again.
    std::fs::write(&lib, "pub fn f() -> u32 { 1 }\n").unwrap();
    assert_eq!(git_commit(&config, &[&output]), head);
}

#[test]
fn untracked_files_count_by_name_and_contents_ignored_ones_not() {
    let (repo, config, output, head) = repo("provenance-untracked");
    std::fs::write(repo.join("build.log"), "ignored by .gitignore\n").unwrap();
    assert_eq!(
        git_commit(&config, &[&output]),
        head,
        "an ignored file is not a change"
    );

    std::fs::write(repo.join("src/new.rs"), "pub fn g() {}\n").unwrap();
    let one = dirty_hash(&git_commit(&config, &[&output]), &head);
    assert_eq!(dirty_hash(&git_commit(&config, &[&output]), &head), one);

    std::fs::write(repo.join("src/new.rs"), "pub fn g() { let _ = 1; }\n").unwrap();
    let other_contents = dirty_hash(&git_commit(&config, &[&output]), &head);
    assert_ne!(one, other_contents, "contents are hashed");

    std::fs::rename(repo.join("src/new.rs"), repo.join("src/renamed.rs")).unwrap();
    let other_name = dirty_hash(&git_commit(&config, &[&output]), &head);
    assert_ne!(other_contents, other_name, "names are hashed");

    std::fs::remove_file(repo.join("src/renamed.rs")).unwrap();
    assert_eq!(git_commit(&config, &[&output]), head);
}

#[test]
fn pbs_build_is_always_recorded() {
    // Compared against: the rule stated in provenance::versions (a missing or empty
    // pbs_build is "unknown", a known one is kept).
    let none = versions(BTreeMap::new());
    assert_eq!(none["pbs_build"], UNKNOWN);
    assert_eq!(none["experiments"], env!("CARGO_PKG_VERSION"));
    let empty = versions(BTreeMap::from([("pbs_build".to_string(), " ".to_string())]));
    assert_eq!(empty["pbs_build"], UNKNOWN);
    let known = versions(BTreeMap::from([(
        "pbs_build".to_string(),
        "abc123-dirty".to_string(),
    )]));
    assert_eq!(known["pbs_build"], "abc123-dirty");
}
