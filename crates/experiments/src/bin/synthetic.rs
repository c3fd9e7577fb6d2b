//! Runs experiment configs with the synthetic workload, through the same library calls as
//! the `pbs` binary: `run CONFIG [--shard i/n] [--threads k]`, `dry-run CONFIG`,
//! `merge OUTPUT INPUT...`, `report RESULTS OUTDIR`, `slurm CONFIG SHARDS [SCRIPT]`.

use std::path::PathBuf;
use std::process::ExitCode;

use experiments::report::{write_report, ReportOptions};
use experiments::slurm::{slurm_script, write_slurm_script, SlurmOptions};
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{Progress, RunOptions, Shard};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn flag<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn run(args: &[String]) -> Result<(), Box<dyn std::error::Error>> {
    let usage = "usage: experiments-synthetic run|dry-run|merge|report|slurm ...";
    let cmd = args.first().ok_or(usage)?;
    let arg = |i: usize| args.get(i).cloned().ok_or(usage);
    match cmd.as_str() {
        "run" => {
            let exp = experiments::load(&PathBuf::from(arg(1)?), validators())?;
            let shard = flag(args, "--shard").map(str::parse::<Shard>).transpose()?;
            let threads = flag(args, "--threads")
                .map(str::parse::<usize>)
                .transpose()?;
            let options = RunOptions {
                shard,
                threads,
                progress: Progress::Auto,
                ..RunOptions::default()
            };
            let s = experiments::run(&exp, &SyntheticRunner, &options)?;
            println!(
                "{} runs: {} already done, {} completed",
                s.total, s.skipped, s.completed
            );
        }
        "dry-run" => {
            let exp = experiments::load(&PathBuf::from(arg(1)?), validators())?;
            let shard = flag(args, "--shard").map(str::parse::<Shard>).transpose()?;
            print!("{}", experiments::dry_run(&exp, shard, &[])?);
        }
        "merge" => {
            let inputs: Vec<PathBuf> = args[2..].iter().map(PathBuf::from).collect();
            let s = experiments::merge::merge(&inputs, &PathBuf::from(arg(1)?))?;
            println!(
                "{} records ({} added, {} duplicates)",
                s.records, s.added, s.duplicates
            );
        }
        "report" => {
            let results = PathBuf::from(arg(1)?);
            let options = ReportOptions::from_manifest(&results)?;
            let files = write_report(&results, &PathBuf::from(arg(2)?), &options)?;
            for f in files {
                println!("{}", f.display());
            }
        }
        "slurm" => {
            let config = std::fs::canonicalize(arg(1)?)?;
            let exp = experiments::load(&config, validators())?;
            let shards: u64 = arg(2)?.parse()?;
            let me = std::env::current_exe()?.display().to_string();
            let command = vec![me, "run".into(), config.display().to_string()];
            let options = SlurmOptions::for_experiment(&exp, shards, command);
            match args.get(3) {
                Some(path) => {
                    write_slurm_script(&options, &PathBuf::from(path))?;
                    println!("{path}");
                }
                None => print!("{}", slurm_script(&options)),
            }
        }
        _ => return Err(usage.into()),
    }
    Ok(())
}
