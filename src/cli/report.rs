//! `pbs report`: Table 1, significance tests and plots from a results directory.

use std::path::PathBuf;

use experiments::report::{write_report, ReportOptions};

/// Arguments of `pbs report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Results directory (an experiment's `output`).
    results: PathBuf,
    /// Where to write the report (default: `<results>/report`).
    out: Option<PathBuf>,
}

/// Writes the report, prints Table 1 and lists the files written.
pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let out = args.out.unwrap_or_else(|| args.results.join("report"));
    let options = ReportOptions::from_manifest(&args.results)?;
    let files = write_report(&args.results, &out, &options)?;
    let table = out.join("table1.md");
    if let Ok(text) = std::fs::read_to_string(&table) {
        println!("{text}");
    }
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
