//! Running an experiment: parallel episodes over a shared work queue, progress bars, durable
//! records, and resume (finished run ids are skipped).

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::config::Experiment;
use crate::episode::EpisodeRunner;
use crate::error::{ExperimentError, StoreError};
use crate::manifest::write_manifest;
use crate::plan::{config_hash, expand, RunSpec};
use crate::provenance::{git_commit, versions};
use crate::record::{EpisodeRecord, Provenance, TimingObserver};
use crate::shard::Shard;
use crate::store::{read_all, RecordWriter};

/// Whether to draw progress bars.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Progress {
    /// On a terminal, unless `CI` is set.
    #[default]
    Auto,
    /// Never.
    Hidden,
}

/// Options of one `run` invocation (the config holds everything else).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Only this shard's runs; `None` = all.
    pub shard: Option<Shard>,
    /// Overrides the config's `threads`.
    pub threads: Option<usize>,
    /// Only runs of these dataset rows (`env.dataset` labels); empty = every row. The manifest
    /// still describes the whole experiment.
    pub datasets: Vec<String>,
    /// Only runs of these decoder entries (`decoder.name`s); empty = every entry.
    pub decoders: Vec<String>,
    /// Only each decoder entry's first this many seeds (e.g. a stage of 10 of 30); `None` = all.
    pub max_seeds: Option<usize>,
    /// Start no episode once this long has passed since the invocation began; episodes
    /// already running finish and are recorded, the rest stay pending for the next
    /// invocation (e.g. a batch job's or a session's wall-clock limit). `None` = no limit.
    pub stop_starting_after: Option<Duration>,
    /// Progress bars.
    pub progress: Progress,
}

/// What a `run` invocation did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSummary {
    /// Runs in this shard.
    pub total: usize,
    /// Already finished before this invocation (skipped).
    pub skipped: usize,
    /// Finished by this invocation.
    pub completed: usize,
    /// Left pending because [`RunOptions::stop_starting_after`] had passed.
    pub not_started: usize,
    /// The records files written, in order: none when no record was, several when records
    /// passed [`crate::store::MAX_RECORDS_FILE_BYTES`].
    pub records_files: Vec<PathBuf>,
}

/// Runs every unfinished episode of `exp` (in `options.shard`) with `runner`.
pub fn run(
    exp: &Experiment,
    runner: &dyn EpisodeRunner,
    options: &RunOptions,
) -> Result<RunSummary, ExperimentError> {
    check_datasets(exp, &options.datasets)?;
    check_decoders(exp, &options.decoders)?;
    let selection = Selection {
        datasets: &options.datasets,
        decoders: &options.decoders,
        max_seeds: options.max_seeds,
    };
    let all = expand(exp);
    let hash = config_hash(&exp.name, &all);
    let shard = options.shard.unwrap_or(Shard::ALL);
    let _locks = lock_shard(exp, &shard, &options.datasets)?;
    let commit = git_commit(
        exp.file.parent().unwrap_or(std::path::Path::new(".")),
        &[&exp.output],
    );
    let versions = versions(runner.versions());
    write_manifest(exp, &all, &hash, &commit, &versions)?;
    let mine: Vec<RunSpec> = all
        .into_iter()
        .filter(|r| shard.contains(&r.run_id) && selection.holds(exp, r))
        .collect();

    let done = read_all(&exp.output)?;
    let mut pending: Vec<&RunSpec> = mine.iter().filter(|r| !is_done(&done, r)).collect();
    // Seed-major: every env x decoder cell gains its next seed before any cell gains two, so an
    // experiment stopped part-way (a session ending, a killed job) leaves balanced cells. Seeds
    // only some decoders have (`decoder.seeds`) come after the experiment's, in order.
    let seed_rank = |seed: u64| {
        let listed = exp.seeds.iter().position(|&s| s == seed);
        (listed.unwrap_or(usize::MAX), seed)
    };
    pending.sort_by_key(|r| seed_rank(r.seed));
    let skipped = mine.len() - pending.len();
    tracing::info!(experiment = %exp.name, shard = %shard, total = mine.len(), skipped, pending = pending.len(), "starting");

    let bar = progress_bar(options.progress, mine.len() as u64, skipped as u64);
    let writer = Mutex::new(RecordWriter::new(&exp.output, &shard.tag()));
    let next = AtomicUsize::new(0);
    let steps = AtomicU64::new(0);
    let stop = AtomicBool::new(false);
    let failures: Mutex<Vec<(String, String)>> = Mutex::new(Vec::new());
    let store_error: Mutex<Option<StoreError>> = Mutex::new(None);
    let completed = AtomicUsize::new(0);
    let started = Instant::now();
    let past_start_limit = || {
        options
            .stop_starting_after
            .is_some_and(|limit| started.elapsed() >= limit)
    };
    let threads = options
        .threads
        .unwrap_or(exp.threads)
        .max(1)
        .min(pending.len().max(1));

    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                if stop.load(Ordering::Relaxed) || past_start_limit() {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(spec) = pending.get(i) else { break };
                let t0 = Instant::now();
                let mut tick = || {
                    let n = steps.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_multiple_of(64) {
                        let rate = n as f64 / started.elapsed().as_secs_f64().max(1e-9);
                        bar.set_message(format!("{rate:.0} env steps/s"));
                    }
                };
                let mut observer = TimingObserver::new(&mut tick);
                let result = runner.run_episode(spec, &mut observer);
                let elapsed = t0.elapsed();
                match result {
                    Ok(result) => {
                        let timing = observer.summary(elapsed, unix_now());
                        let record = EpisodeRecord {
                            run_id: spec.run_id.clone(),
                            experiment: exp.name.clone(),
                            env: spec.env.clone(),
                            dataset: spec.dataset.clone(),
                            decoder: spec.decoder.clone(),
                            decoder_kind: spec.decoder_kind.clone(),
                            variant: spec.variant.clone(),
                            params: spec.params.clone(),
                            swept: spec.swept.clone(),
                            seed: spec.seed,
                            episode_length: spec.episode_length,
                            runtime: spec.runtime,
                            raw_return: result.raw_return,
                            normalized_return: result.normalized_return,
                            length: result.length,
                            outcome: result.outcome,
                            diagnostics: result.diagnostics,
                            series: result.series,
                            replay: result.replay,
                            timing,
                            provenance: Provenance {
                                commit: commit.clone(),
                                versions: versions.clone(),
                                config_hash: hash.clone(),
                                model_hash: spec.model_hash.clone(),
                            },
                        };
                        let appended = writer.lock().expect("writer lock").append(&record);
                        if let Err(e) = appended {
                            stop.store(true, Ordering::Relaxed);
                            store_error.lock().expect("error lock").get_or_insert(e);
                            break;
                        }
                        completed.fetch_add(1, Ordering::Relaxed);
                        bar.inc(1);
                    }
                    Err(e) => {
                        tracing::error!(run_id = %spec.run_id, env = %spec.env, decoder = %spec.variant, seed = spec.seed, error = %e, "episode failed");
                        failures.lock().expect("failure lock").push((spec.run_id.clone(), e.message));
                    }
                }
            });
        }
    });
    bar.finish_and_clear();

    if let Some(e) = store_error.into_inner().expect("error lock") {
        return Err(e.into());
    }
    let failures = failures.into_inner().expect("failure lock");
    let completed = completed.into_inner();
    if let Some((id, msg)) = failures.first() {
        return Err(ExperimentError::Episodes {
            failed: failures.len(),
            attempted: completed + failures.len(),
            first_run_id: id.clone(),
            first_error: msg.clone(),
        });
    }
    let not_started = pending.len().saturating_sub(next.into_inner());
    if not_started > 0 {
        tracing::info!(
            experiment = %exp.name,
            not_started,
            "stopped starting episodes (--stop-starting-after); run again to continue"
        );
    }
    let writer = writer.into_inner().expect("writer lock");
    Ok(RunSummary {
        total: mine.len(),
        skipped,
        completed,
        not_started,
        records_files: writer.files().to_vec(),
    })
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn progress_bar(mode: Progress, total: u64, done: u64) -> ProgressBar {
    let visible = mode == Progress::Auto
        && std::io::stderr().is_terminal()
        && std::env::var_os("CI").is_none();
    let target = if visible {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(total), target);
    let style = ProgressStyle::with_template(
        "{bar:30} {pos}/{len} episodes  {msg}  elapsed {elapsed}  ETA {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_position(done);
    bar.reset_eta();
    bar
}

/// One line per run for `--dry-run`: what the config expands to and what is already done.
pub fn dry_run(
    exp: &Experiment,
    shard: Option<Shard>,
    datasets: &[String],
) -> Result<String, ExperimentError> {
    dry_run_selected(
        exp,
        shard,
        &Selection {
            datasets,
            ..Selection::default()
        },
    )
}

/// [`dry_run`] of the runs `selection` holds.
pub fn dry_run_selected(
    exp: &Experiment,
    shard: Option<Shard>,
    selection: &Selection<'_>,
) -> Result<String, ExperimentError> {
    check_datasets(exp, selection.datasets)?;
    check_decoders(exp, selection.decoders)?;
    let shard = shard.unwrap_or(Shard::ALL);
    let done = read_all(&exp.output)?;
    let mut out = String::new();
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    out.push_str("run_id                    shard  status   env                dataset                      decoder                          seed\n");
    for r in expand(exp)
        .iter()
        .filter(|r| shard.contains(&r.run_id) && selection.holds(exp, r))
    {
        let status = if is_done(&done, r) { "done" } else { "pending" };
        *counts.entry(status).or_default() += 1;
        let s = crate::shard::shard_of(&r.run_id, shard.count);
        out.push_str(&format!(
            "{:<25} {:<6} {:<8} {:<18} {:<28} {:<32} {}\n",
            r.run_id, s, status, r.env, r.dataset, r.variant, r.seed
        ));
    }
    out.push_str(&format!(
        "{} runs in shard {shard}: {} pending, {} done; output {}\n",
        counts.values().sum::<usize>(),
        counts.get("pending").copied().unwrap_or(0),
        counts.get("done").copied().unwrap_or(0),
        exp.output.display()
    ));
    Ok(out)
}

/// Whether `done` holds a record of `run`, under its id or its legacy id (a record made before
/// run ids hashed resolved params).
pub(crate) fn is_done<T>(done: &BTreeMap<String, T>, run: &RunSpec) -> bool {
    done_record(done, run).is_some()
}

/// The entry of `done` that holds `run`'s record, under its id or its legacy id.
pub(crate) fn done_record<'a, T>(done: &'a BTreeMap<String, T>, run: &RunSpec) -> Option<&'a T> {
    done.get(&run.run_id)
        .or_else(|| done.get(&run.legacy_run_id))
}

/// Whether `dataset` is in the selection (an empty selection holds every dataset).
fn selected(datasets: &[String], dataset: &str) -> bool {
    datasets.is_empty() || datasets.iter().any(|d| d == dataset)
}

/// Which of an experiment's runs one invocation plays or lists.
#[derive(Debug, Clone, Copy, Default)]
pub struct Selection<'a> {
    /// Only these dataset rows; empty = every row.
    pub datasets: &'a [String],
    /// Only these decoder entries; empty = every entry.
    pub decoders: &'a [String],
    /// Only each decoder entry's first this many seeds; `None` = all.
    pub max_seeds: Option<usize>,
}

impl Selection<'_> {
    /// Whether `run` of `exp` is selected.
    pub(crate) fn holds(&self, exp: &Experiment, run: &RunSpec) -> bool {
        let entry = exp.decoders.iter().find(|d| d.name == run.decoder);
        let seeds = entry.and_then(|d| d.seeds.as_ref()).unwrap_or(&exp.seeds);
        let seed_ok = self.max_seeds.is_none_or(|n| {
            seeds
                .iter()
                .position(|s| *s == run.seed)
                .is_some_and(|i| i < n)
        });
        selected(self.datasets, &run.dataset) && selected(self.decoders, &run.decoder) && seed_ok
    }
}

/// The first name of `given` that `known` lacks, with `known` comma-separated.
fn first_unknown(given: &[String], known: &[&str]) -> Option<(String, String)> {
    given
        .iter()
        .find(|g| !known.contains(&g.as_str()))
        .map(|g| (g.clone(), known.join(", ")))
}

/// Refuses a selected decoder name that no `[[decoder]]` of `exp` has.
pub(crate) fn check_decoders(exp: &Experiment, decoders: &[String]) -> Result<(), ExperimentError> {
    let known: Vec<&str> = exp.decoders.iter().map(|e| e.name.as_str()).collect();
    match first_unknown(decoders, &known) {
        Some((given, known)) => Err(ExperimentError::UnknownDecoder {
            config: exp.file.clone(),
            given,
            known,
        }),
        None => Ok(()),
    }
}

/// Refuses a selected dataset label that no `[[env]]` of `exp` has.
pub(crate) fn check_datasets(exp: &Experiment, datasets: &[String]) -> Result<(), ExperimentError> {
    let known: Vec<&str> = exp.envs.iter().map(|e| e.dataset.as_str()).collect();
    match first_unknown(datasets, &known) {
        Some((given, known)) => Err(ExperimentError::UnknownDataset {
            config: exp.file.clone(),
            given,
            known,
        }),
        None => Ok(()),
    }
}

/// Takes `OUTPUT/.lock-SHARD-DATASET` for every dataset row the invocation runs (all rows when
/// `datasets` is empty), for the life of the returned files (the OS releases them when the
/// process ends, however it ends): a second `run` that would play any of the same episodes
/// refuses to start, while runs of other shards or other rows go side by side. Shards of a
/// different count overlap (`0/1` holds everything `1/2` holds), so a live lock of the same row
/// with another count refuses the run too.
fn lock_shard(
    exp: &Experiment,
    shard: &Shard,
    datasets: &[String],
) -> Result<ShardLocks, ExperimentError> {
    let output = &exp.output;
    std::fs::create_dir_all(output).map_err(|source| ExperimentError::Write {
        path: output.to_path_buf(),
        source,
    })?;
    let mut rows: Vec<&str> = exp
        .envs
        .iter()
        .map(|e| e.dataset.as_str())
        .filter(|d| selected(datasets, d))
        .collect();
    rows.sort_unstable();
    rows.dedup();
    let mut held = ShardLocks(Vec::with_capacity(rows.len()));
    for row in rows {
        let path = output.join(format!(".lock-{}-{row}", shard.tag()));
        let write_err = |source| ExperimentError::Write {
            path: path.clone(),
            source,
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(write_err)?;
        match file.try_lock() {
            Ok(()) => held.0.push(file),
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(ExperimentError::Busy {
                    output: output.to_path_buf(),
                    shard: shard.to_string(),
                    lock: path,
                })
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(write_err(e)),
        }
        if let Some(lock) = live_lock_of_other_count(output, shard.count, row)? {
            return Err(ExperimentError::Busy {
                output: output.to_path_buf(),
                shard: shard.to_string(),
                lock,
            });
        }
    }
    Ok(held)
}

/// The shard locks a `run` holds. Dropping them unlocks explicitly: a child process forked
/// meanwhile (git for the provenance, an episode worker) shares the open files until it execs,
/// and a mere close would leave the lock held through that window.
struct ShardLocks(Vec<std::fs::File>);

impl Drop for ShardLocks {
    fn drop(&mut self) {
        for file in &self.0 {
            let _ = file.unlock(); // the OS releases it at exit if this fails
        }
    }
}

/// A lock file of `row` for a shard count other than `count` that a live process holds.
/// Probing takes the lock for an instant; a stale file (its process gone) is left in place.
fn live_lock_of_other_count(
    output: &Path,
    count: u64,
    row: &str,
) -> Result<Option<PathBuf>, ExperimentError> {
    let read_err = |source| ExperimentError::Write {
        path: output.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(output).map_err(read_err)? {
        let path = entry.map_err(read_err)?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some((other_count, other_row)) = name
            .strip_prefix(".lock-shard-")
            .and_then(|rest| rest.split_once("-of-"))
            .and_then(|(_, rest)| rest.split_once('-'))
        else {
            continue;
        };
        if other_row != row || other_count.parse::<u64>().ok() == Some(count) {
            continue;
        }
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(|source| ExperimentError::Write {
                path: path.clone(),
                source,
            })?;
        match file.try_lock() {
            // stale; unlock at once (not at close, which a forked child could delay)
            Ok(()) => file.unlock().map_err(|source| ExperimentError::Write {
                path: path.clone(),
                source,
            })?,
            Err(std::fs::TryLockError::WouldBlock) => return Ok(Some(path)),
            Err(std::fs::TryLockError::Error(source)) => {
                return Err(ExperimentError::Write { path, source })
            }
        }
    }
    Ok(None)
}
