//! Provenance gathered once per run invocation: code commit and versions.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Hex digits of the change hash in a dirty commit (`<sha>-dirty-<hex>`).
pub const DIRTY_HASH_HEX: usize = checkout_id::HASH_HEX;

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
    let Some(commit) = checkout_id::head(dir) else {
        return UNKNOWN.into();
    };
    checkout_id::dirty_id(commit, changes_hash(dir, outputs))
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
        let top = checkout_id::top(dir)?;
        abs.strip_prefix(&top).ok().map(Path::to_path_buf)
    };
    relative().unwrap_or_else(|| path.to_path_buf())
}

/// The hash of the changes outside `outputs` and the other experiments' output directories
/// ([`checkout_id::changes_hash`]): `None` when git fails; `Some(None)` for a clean tree, else
/// `Some(Some(hash))`.
fn changes_hash(dir: &Path, outputs: &[&Path]) -> Option<Option<String>> {
    let top = checkout_id::top(dir)?;
    let mut pathspec = vec![".".to_string()];
    pathspec.extend(excludes(&top, outputs));
    let changed = checkout_id::changed_names(&top, &pathspec)?;
    pathspec.extend(
        output_dirs_holding(&top, &changed)
            .into_iter()
            .map(|d| format!(":(exclude,literal){}", d.display())),
    );
    checkout_id::changes_hash(&top, &pathspec)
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

/// The value recorded for a version that cannot be known.
pub const UNKNOWN: &str = checkout_id::UNKNOWN;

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
