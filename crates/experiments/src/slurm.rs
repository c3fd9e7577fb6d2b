//! A Slurm job-array script for a config: task `i` of `n` runs shard `i/n`. All tasks may
//! write into one shared output directory (each process has its own records file) or into
//! separate ones to be merged later.

use std::path::PathBuf;

/// What goes into the `#SBATCH` header and the command each task runs.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// Number of shards = array tasks.
    pub shards: u64,
    /// Program and arguments before `--shard`, e.g. `["/opt/pbs/bin/pbs", "run", "exp.toml"]`.
    pub command: Vec<String>,
    /// Job name.
    pub job_name: String,
    /// Directory for the tasks' stdout/stderr (`%A_%a.out`).
    pub log_dir: PathBuf,
    /// Working directory of every task.
    pub workdir: PathBuf,
    /// CPUs per task (the config's `threads`).
    pub cpus_per_task: usize,
    /// `--partition`, if any.
    pub partition: Option<String>,
    /// `--time` limit (e.g. `04:00:00`), if any.
    pub time: Option<String>,
    /// `--mem` (e.g. `8G`), if any.
    pub mem: Option<String>,
    /// At most this many tasks at once (`--array=0-N%K`), if any.
    pub max_parallel: Option<u64>,
    /// Further `#SBATCH` lines, verbatim (e.g. `--account=rl`).
    pub extra_sbatch: Vec<String>,
}

/// Quotes a word for POSIX sh.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:@%+,".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The batch script text.
pub fn slurm_script(o: &SlurmOptions) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let array = match o.max_parallel {
        Some(k) => format!("0-{}%{k}", o.shards.saturating_sub(1)),
        None => format!("0-{}", o.shards.saturating_sub(1)),
    };
    let mut sbatch = vec![
        format!("--job-name={}", o.job_name),
        format!("--array={array}"),
        format!("--cpus-per-task={}", o.cpus_per_task.max(1)),
        "--ntasks=1".to_string(),
        format!("--chdir={}", o.workdir.display()),
        format!("--output={}/%A_%a.out", o.log_dir.display()),
    ];
    if let Some(p) = &o.partition {
        sbatch.push(format!("--partition={p}"));
    }
    if let Some(t) = &o.time {
        sbatch.push(format!("--time={t}"));
    }
    if let Some(m) = &o.mem {
        sbatch.push(format!("--mem={m}"));
    }
    sbatch.extend(o.extra_sbatch.iter().cloned());
    for line in sbatch {
        s.push_str(&format!("#SBATCH {line}\n"));
    }
    s.push_str(&format!(
        "# Shard i of {n} runs the runs whose id hashes to i (mod {n}); rerunning a task resumes it.\n",
        n = o.shards
    ));
    s.push_str("set -euo pipefail\n");
    let cmd: Vec<String> = o.command.iter().map(|w| shell_quote(w)).collect();
    s.push_str(&format!(
        "exec {} --shard \"${{SLURM_ARRAY_TASK_ID}}/{}\"\n",
        cmd.join(" "),
        o.shards
    ));
    s
}

impl SlurmOptions {
    /// Defaults for `exp`: job name from the experiment, logs in `<output>/slurm`, one CPU per
    /// configured thread, working directory the current one. `command` is the program and
    /// arguments before `--shard` (typically `[pbs, run, CONFIG]`, absolute paths preferred).
    pub fn for_experiment(exp: &crate::Experiment, shards: u64, command: Vec<String>) -> Self {
        SlurmOptions {
            shards,
            command,
            job_name: exp.name.clone(),
            log_dir: exp.output.join("slurm"),
            workdir: std::env::current_dir().unwrap_or_else(|_| PathBuf::from(".")),
            cpus_per_task: exp.threads,
            partition: None,
            time: None,
            mem: None,
            max_parallel: None,
            extra_sbatch: Vec::new(),
        }
    }
}

/// Writes the script to `path` (mode 0755) and creates its log directory, which Slurm does
/// not create itself (a task whose `--output` directory is missing fails at start).
pub fn write_slurm_script(
    o: &SlurmOptions,
    path: &std::path::Path,
) -> Result<(), crate::ExperimentError> {
    let err = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| crate::ExperimentError::Write { path, source }
    };
    std::fs::create_dir_all(&o.log_dir).map_err(err(&o.log_dir))?;
    crate::manifest::write_atomic(path, &slurm_script(o))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
            .map_err(err(path))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_has_array_and_shard_command() {
        let o = SlurmOptions {
            shards: 4,
            command: vec!["pbs".into(), "run".into(), "my exp.toml".into()],
            job_name: "abl".into(),
            log_dir: "logs".into(),
            workdir: "/w".into(),
            cpus_per_task: 2,
            partition: Some("gpu".into()),
            time: None,
            mem: None,
            max_parallel: Some(2),
            extra_sbatch: vec![],
        };
        let s = slurm_script(&o);
        assert!(s.contains("#SBATCH --array=0-3%2\n"));
        assert!(s.contains("#SBATCH --partition=gpu\n"));
        assert!(
            s.contains("exec pbs run 'my exp.toml' --shard \"${SLURM_ARRAY_TASK_ID}/4\"\n"),
            "{s}"
        );
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
    }
}
