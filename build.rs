//! Embeds the commit the `pbs` binary was built from into its records' provenance
//! (`versions.pbs_build`): the config's checkout, which `provenance.commit` names, may be
//! another commit, or no repository at all.

use std::process::Command;

fn git(args: &[&str]) -> Option<Vec<u8>> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then_some(out.stdout)
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"])
        .map(|o| String::from_utf8_lossy(&o).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|o| !o.is_empty());
    let suffix = if dirty { "-dirty" } else { "" };
    println!("cargo:rustc-env=PBS_BUILD_COMMIT={commit}{suffix}");
    // A commit moves HEAD's branch and rewrites the index; staging rewrites the index.
    println!("cargo:rerun-if-changed=.git/HEAD");
    println!("cargo:rerun-if-changed=.git/index");
}
