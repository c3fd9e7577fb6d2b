//! The `pbs` build id (`versions.pbs_build`) against git itself: the commit `git rev-parse HEAD`
//! names, clean or with a hash of the code's changes, in repositories made here; and the id the
//! build script embedded matches this checkout's state now (a stale id would name code the
//! binary was not built from).

#[path = "../build/build_id.rs"]
mod build_id;

use std::fs;
use std::path::Path;
use std::process::Command;

use build_id::{build_id, watched_paths};
use checkout_id::HASH_HEX;

fn git(dir: &Path, args: &[&str]) -> String {
    let out = Command::new("git")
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

/// A repository with one commit holding `src/main.rs` and `results/x/records/a.jsonl`.
fn repo() -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    git(d, &["init", "-q"]);
    git(d, &["config", "user.email", "t@example.org"]);
    git(d, &["config", "user.name", "t"]);
    fs::create_dir_all(d.join("src")).unwrap();
    fs::create_dir_all(d.join("results/x/records")).unwrap();
    fs::write(d.join("src/main.rs"), "fn main() {}\n").unwrap();
    fs::write(d.join("results/x/records/a.jsonl"), "{}\n").unwrap();
    git(d, &["add", "."]);
    git(d, &["commit", "-q", "-m", "one"]);
    let head = git(d, &["rev-parse", "HEAD"]);
    (dir, head)
}

#[test]
fn a_clean_checkout_is_its_head_and_results_do_not_count() {
    let (dir, head) = repo();
    assert_eq!(build_id(dir.path()), head);
    // Records and other files outside the code paths do not change the binary.
    fs::write(dir.path().join("results/x/records/a.jsonl"), "{}\n{}\n").unwrap();
    fs::write(dir.path().join("notes.md"), "untracked\n").unwrap();
    assert_eq!(build_id(dir.path()), head);
}

#[test]
fn a_code_change_gives_a_hash_that_names_the_change() {
    let (dir, head) = repo();
    let main = dir.path().join("src/main.rs");
    fs::write(&main, "fn main() { println!(); }\n").unwrap();
    let first = build_id(dir.path());
    let hash = first
        .strip_prefix(&format!("{head}-dirty-"))
        .unwrap_or_else(|| panic!("{first} names {head} and a change"));
    assert_eq!(hash.len(), HASH_HEX);
    assert!(hash.chars().all(|c| c.is_ascii_hexdigit()));
    // The same change gives the same id; another change another one; an untracked source too.
    assert_eq!(build_id(dir.path()), first);
    fs::write(&main, "fn main() { println!(\"x\"); }\n").unwrap();
    let second = build_id(dir.path());
    assert_ne!(second, first);
    fs::write(&main, "fn main() {}\n").unwrap();
    assert_eq!(build_id(dir.path()), head);
    fs::write(dir.path().join("src/new.rs"), "\n").unwrap();
    assert!(build_id(dir.path()).starts_with(&format!("{head}-dirty-")));
}

#[test]
fn outside_a_repository_it_is_unknown() {
    let dir = tempfile::tempdir().expect("temp dir");
    // GIT_CEILING_DIRECTORIES is not set by cargo; a temp dir under a repository is unlikely.
    if Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(dir.path())
        .output()
        .is_ok_and(|o| o.status.success())
    {
        return;
    }
    assert_eq!(build_id(dir.path()), "unknown");
}

#[test]
fn the_build_script_watches_the_code_and_git_state() {
    let (dir, _) = repo();
    let watched = watched_paths(dir.path());
    for p in ["src", "Cargo.lock", "build.rs"] {
        assert!(
            watched.contains(&dir.path().join(p)),
            "{p} watched: {watched:?}"
        );
    }
    let git_dir = fs::canonicalize(dir.path().join(".git")).unwrap();
    for name in ["HEAD", "index"] {
        assert!(
            watched
                .iter()
                .any(|p| fs::canonicalize(p).is_ok_and(|p| p == git_dir.join(name))),
            "{name} watched: {watched:?}"
        );
    }
    let branch = git(dir.path(), &["symbolic-ref", "HEAD"]);
    assert!(
        watched.iter().any(|p| p.ends_with(&branch)),
        "{branch} watched: {watched:?}"
    );
}

#[test]
fn the_embedded_id_is_this_checkouts_id_now() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let now = build_id(root);
    if now == "unknown" {
        return; // built outside a repository (a source archive): nothing to compare.
    }
    assert_eq!(
        env!("PBS_BUILD_COMMIT"),
        now,
        "the build script re-runs when the code changes"
    );
}
