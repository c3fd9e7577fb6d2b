//! The options that choose which of an experiment's runs a subcommand plays, lists or prices.

use experiments::runner::Selection;
use experiments::Shard;

/// `--shard`, `--dataset`, `--decoder` and `--max-seeds`, shared by `pbs run`, `pbs dry-run`
/// and `pbs estimate`.
#[derive(Debug, clap::Args)]
pub struct SelectionArgs {
    /// Only shard `i` of `n` (e.g. `0/4`).
    #[arg(long)]
    pub shard: Option<Shard>,
    /// Only this dataset row (an `env.dataset` label; repeat for several), e.g. to finish one
    /// row's seeds first.
    #[arg(long = "dataset", value_name = "LABEL")]
    pub datasets: Vec<String>,
    /// Only this decoder entry (a `decoder.name`; repeat for several), e.g. one stage.
    #[arg(long = "decoder", value_name = "NAME")]
    pub decoders: Vec<String>,
    /// Only each decoder entry's first N seeds (e.g. 10 of its 30 first).
    #[arg(long, value_name = "N")]
    pub max_seeds: Option<usize>,
}

impl SelectionArgs {
    /// The runs these options select, for the experiments crate.
    pub fn selection(&self) -> Selection<'_> {
        Selection {
            datasets: &self.datasets,
            decoders: &self.decoders,
            max_seeds: self.max_seeds,
        }
    }
}
