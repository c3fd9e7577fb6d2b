//! `pbs render`: an animated GIF of a recorded episode, replayed in Gymnasium with MuJoCo's
//! offscreen renderer (`models/replay/render.py`; EGL, or `MUJOCO_GL=osmesa`).

use std::ffi::OsString;
use std::path::PathBuf;

/// Arguments of `pbs render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// A records file (`OUTPUT/records/*.jsonl`), or with `--median` a results directory.
    records: PathBuf,
    /// The GIF to write.
    out: PathBuf,
    /// The run to render (default: the file's first record).
    #[arg(long, conflicts_with = "median")]
    run: Option<String>,
    /// Render the median episode by return of the cell `--dataset` / `--decoder` (of an even
    /// count, the lower middle one; ties by run id).
    #[arg(long, requires_all = ["dataset", "decoder"])]
    median: bool,
    /// With `--median`: the dataset row (an `env.dataset` label).
    #[arg(long, requires = "median")]
    dataset: Option<String>,
    /// With `--median`: the decoder entry (a `decoder.name`).
    #[arg(long, requires = "median")]
    decoder: Option<String>,
    /// Environment steps per frame.
    #[arg(long, default_value_t = 4)]
    every: usize,
    /// Frame width and height in pixels.
    #[arg(long, default_value_t = 200)]
    size: usize,
    /// The Python with Gymnasium (default: `PBS_PYTHON`, else the checkout's `.venv`).
    #[arg(long)]
    python: Option<PathBuf>,
}

/// Writes the GIF and prints its size.
pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let mut argv: Vec<OsString> = vec![args.records.into(), args.out.into()];
    if let Some(run) = args.run {
        argv.extend(["--run".into(), run.into()]);
    }
    if args.median {
        argv.push("--median".into());
    }
    for (flag, value) in [("--dataset", args.dataset), ("--decoder", args.decoder)] {
        if let Some(v) = value {
            argv.extend([flag.into(), v.into()]);
        }
    }
    argv.extend([
        "--every".into(),
        args.every.to_string().into(),
        "--size".into(),
        args.size.to_string().into(),
    ]);
    super::python::run_module(args.python, "replay.render", argv)
}
