//! The commit recorded with every result: `-dirty` when tracked files differ from HEAD, except
//! the experiment's own outputs (checked against a real git repository made here).

mod common;

use std::path::Path;
use std::process::Command;

use common::scratch;
use experiments::provenance::git_commit;

fn git(dir: &Path, args: &[&str]) -> String {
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
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn own_outputs_do_not_make_the_tree_dirty() {
    let repo = scratch("provenance");
    git(&repo, &["init", "-q"]);
    std::fs::create_dir_all(repo.join("experiments")).unwrap();
    std::fs::create_dir_all(repo.join("results/exp")).unwrap();
    std::fs::write(repo.join("experiments/exp.toml"), "name = \"exp\"\n").unwrap();
    std::fs::write(repo.join("results/exp/manifest.json"), "{}\n").unwrap();
    git(&repo, &["add", "."]);
    git(&repo, &["commit", "-q", "-m", "init"]);
    let head = git(&repo, &["rev-parse", "HEAD"]);
    let config_dir = repo.join("experiments");
    let output = repo.join("results/exp");

    assert_eq!(git_commit(&config_dir, &[&output]), head, "clean tree");

    // The run rewrites its own manifest: still the commit, unless nothing is excluded.
    std::fs::write(output.join("manifest.json"), "{\"rewritten\": true}\n").unwrap();
    assert_eq!(git_commit(&config_dir, &[&output]), head);
    assert_eq!(git_commit(&config_dir, &[]), format!("{head}-dirty"));

    // An output directory outside the repository is ignored, not an error.
    let elsewhere = scratch("provenance-outside");
    assert_eq!(
        git_commit(&config_dir, &[&output, &elsewhere]),
        head,
        "outside path ignored"
    );

    // A changed config is code: dirty whatever the outputs.
    std::fs::write(config_dir.join("exp.toml"), "name = \"changed\"\n").unwrap();
    assert_eq!(git_commit(&config_dir, &[&output]), format!("{head}-dirty"));
}

#[test]
fn outside_a_repository_is_unknown() {
    // The scratch base is inside this workspace's (ignored) target dir, so use the filesystem
    // root's temp dir, which no repository contains on CI or here.
    let dir = std::env::temp_dir();
    if Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(&dir)
        .output()
        .is_ok_and(|o| o.status.success())
    {
        return; // the temp dir is inside a repository on this machine: nothing to check
    }
    assert_eq!(git_commit(&dir, &[]), "unknown");
}
