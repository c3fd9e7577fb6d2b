//! The commit recorded with every result: `-dirty` when tracked files differ from HEAD, except
//! the outputs of experiments (checked against a real git repository made here).

mod common;

use std::path::Path;
use std::process::Command;

use common::scratch;
use experiments::provenance::{checkout_path, git_commit};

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

/// Commits everything in `repo` and returns the new HEAD.
fn commit_all(repo: &Path) -> String {
    git(repo, &["add", "."]);
    git(repo, &["commit", "-q", "-m", "init"]);
    git(repo, &["rev-parse", "HEAD"])
}

/// A new git repository named `name` holding `experiments/exp.toml` (not committed).
fn repository_with_config(name: &str) -> std::path::PathBuf {
    let repo = scratch(name);
    git(&repo, &["init", "-q"]);
    std::fs::create_dir_all(repo.join("experiments")).unwrap();
    std::fs::write(repo.join("experiments/exp.toml"), "name = \"exp\"\n").unwrap();
    repo
}

#[test]
fn own_outputs_do_not_make_the_tree_dirty() {
    let repo = repository_with_config("provenance");
    std::fs::create_dir_all(repo.join("results/exp")).unwrap();
    std::fs::write(repo.join("results/exp/manifest.json"), "{}\n").unwrap();
    let head = commit_all(&repo);
    let config_dir = repo.join("experiments");
    let output = repo.join("results/exp");

    assert_eq!(git_commit(&config_dir, &[&output]), head, "clean tree");

    // The run rewrites its own manifest: still the commit, unless nothing is excluded.
    std::fs::write(output.join("manifest.json"), "{\"rewritten\": true}\n").unwrap();
    assert_eq!(git_commit(&config_dir, &[&output]), head);
    assert!(git_commit(&config_dir, &[]).starts_with(&format!("{head}-dirty-")));

    // An output directory outside the repository is ignored, not an error.
    let elsewhere = scratch("provenance-outside");
    assert_eq!(
        git_commit(&config_dir, &[&output, &elsewhere]),
        head,
        "outside path ignored"
    );

    // A changed config is code: dirty whatever the outputs.
    std::fs::write(config_dir.join("exp.toml"), "name = \"changed\"\n").unwrap();
    assert!(git_commit(&config_dir, &[&output]).starts_with(&format!("{head}-dirty-")));
}

#[test]
fn other_experiments_outputs_do_not_make_the_tree_dirty() {
    // Against git's own view of the tree: stage (c)'s uncommitted records, then stage (b) run
    // from the same checkout. Its commit stays clean while the only changes are inside output
    // directories (a manifest.json beside a records folder), and turns dirty for anything else.
    let repo = repository_with_config("provenance-others");
    std::fs::create_dir_all(repo.join("results/done/records")).unwrap();
    std::fs::write(repo.join("results/done/manifest.json"), "{}\n").unwrap();
    std::fs::write(repo.join("results/done/records/a.jsonl"), "{}\n").unwrap();
    let head = commit_all(&repo);
    let config_dir = repo.join("experiments");
    let output = repo.join("results/exp");

    // Another experiment's new, untracked output directory and a tracked one's new records.
    std::fs::create_dir_all(repo.join("results/other/records")).unwrap();
    std::fs::write(repo.join("results/other/manifest.json"), "{}\n").unwrap();
    std::fs::write(repo.join("results/other/records/s.jsonl"), "{\"x\": 1}\n").unwrap();
    std::fs::write(repo.join("results/done/records/a.jsonl"), "{}\n{}\n").unwrap();
    std::fs::write(repo.join("results/done/records/b.jsonl"), "{}\n").unwrap();
    assert!(
        !git(&repo, &["status", "--porcelain"]).is_empty(),
        "git sees changes"
    );
    assert_eq!(git_commit(&config_dir, &[&output]), head, "outputs only");

    // A `records` folder without a manifest beside it is not an output directory.
    std::fs::create_dir_all(repo.join("src/records")).unwrap();
    std::fs::write(repo.join("src/records/code.rs"), "fn f() {}\n").unwrap();
    let dirty = git_commit(&config_dir, &[&output]);
    assert!(dirty.starts_with(&format!("{head}-dirty-")), "{dirty}");
    // The hash covers that file, not the outputs: more records leave it as it is.
    std::fs::write(repo.join("results/other/records/t.jsonl"), "{}\n").unwrap();
    assert_eq!(git_commit(&config_dir, &[&output]), dirty);
}

#[test]
fn paths_in_a_checkout_are_named_from_its_root() {
    // Against the repository's layout made here: the config and a model reached through
    // `experiments/..`, as a run started from `experiments/` spells them.
    let repo = repository_with_config("provenance-paths");
    std::fs::create_dir_all(repo.join("models/m")).unwrap();
    let config = repo.join("experiments/exp.toml");
    let model = repo.join("experiments/../models/m");
    assert_eq!(checkout_path(&config), Path::new("experiments/exp.toml"));
    assert_eq!(checkout_path(&model), Path::new("models/m"));
    // A path that does not exist is kept as given.
    let missing = Path::new("../no/such/model");
    assert_eq!(checkout_path(missing), missing);
}

/// A fresh empty directory in the system temp dir, with git's repository search stopped at
/// the temp dir (`GIT_CEILING_DIRECTORIES`, inherited by the git that `git_commit` spawns), so
/// it is outside any repository even where the temp dir itself lies inside one. The variable
/// is set for the whole test process; it cannot hide the other test's repository, which git
/// finds at or just above that test's directories, below the target dir, before reaching
/// the temp dir.
fn outside_any_repository() -> std::path::PathBuf {
    let base = std::env::temp_dir().canonicalize().unwrap();
    let dir = base.join(format!("provenance-outside-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::env::set_var("GIT_CEILING_DIRECTORIES", &base);
    for var in ["GIT_DIR", "GIT_WORK_TREE"] {
        std::env::remove_var(var);
    }
    dir
}

#[test]
fn outside_a_repository_is_unknown() {
    // Against git itself: the directory must not be in a repository for git either.
    let dir = outside_any_repository();
    let probe = Command::new("git")
        .args(["rev-parse", "--git-dir"])
        .current_dir(&dir)
        .output()
        .expect("git runs");
    assert!(
        !probe.status.success(),
        "{} is in a repository: {}",
        dir.display(),
        String::from_utf8_lossy(&probe.stdout)
    );
    assert_eq!(git_commit(&dir, &[]), "unknown");
    std::fs::remove_dir_all(&dir).unwrap();
}
