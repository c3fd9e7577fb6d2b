"""Print where each SAC run and dataset stands (for monitoring the long generation job).

Run from `models/`:  python -m data.status [--data ../data]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from data.build_dataset import BuildError, KINDS, choose_medium, dataset_id
from data.envs import SUPPORTED_ENVS


def print_table(data: Path) -> None:
    """Markdown table of every built dataset's size and return statistics (from manifests)."""
    print("| dataset | behaviour policy | transitions | episodes | MB | return mean ± std | normalised mean ± std |")
    print("|---|---|---|---|---|---|---|")
    for env in SUPPORTED_ENVS:
        for kind in KINDS:
            path = data / "minari" / dataset_id(env, kind) / "manifest.json"
            if not path.is_file():
                continue
            m = json.loads(path.read_text())
            bp = m.get("behaviour_policy", {})
            if "sac_step" in bp:
                pol = f"SAC step {bp['sac_step']}"
            elif "sac_replay_up_to_step" in bp:
                pol = f"SAC buffer 0..{bp['sac_replay_up_to_step']}"
            else:
                pol = "medium + expert" if kind == "medium-expert" else "file"
            r = m["returns"]["all_episodes"]
            print(
                f"| {m['dataset_id']} | {pol} | {m['transitions']} | {m['episodes']} | "
                f"{m['main_data_bytes'] / 1e6:.1f} | {r['mean']:.0f} ± {r['std']:.0f} | "
                f"{r['normalized_mean']:.1f} ± {r['normalized_std']:.1f} |"
            )


def print_curve(data: Path, env: str) -> None:
    """Markdown table of a SAC run's snapshot evaluations."""
    m = json.loads((data / "sac" / env / "manifest.json").read_text())
    print("| step | return (stochastic) | normalised | return (deterministic) | normalised |")
    print("|---|---|---|---|---|")
    for s in m["snapshots"]:
        print(
            f"| {s['step']} | {s['mean_stochastic']:.0f} | {s['normalized_stochastic']:.1f} | "
            f"{s['mean_deterministic']:.0f} | {s['normalized_deterministic']:.1f} |"
        )


def main() -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "data"))
    p.add_argument("--table", action="store_true", help="print the datasets as a markdown table")
    p.add_argument("--curve", metavar="ENV", help="print ENV's SAC learning curve as a table")
    args = p.parse_args()
    data = Path(args.data)
    if args.curve:
        print_curve(data, args.curve)
        return
    if args.table:
        print_table(data)
        return
    for env in SUPPORTED_ENVS:
        mpath = data / "sac" / env / "manifest.json"
        if not mpath.is_file():
            print(f"{env}: not started")
            continue
        m = json.loads(mpath.read_text())
        snaps = m["snapshots"]
        last = snaps[-1] if snaps else None
        line = f"{env}: step {m.get('checkpoint_step', 0)}/{m['target_steps']}"
        if last:
            line += (
                f", last eval {last['mean_stochastic']:.0f} (norm {last['normalized_stochastic']:.1f}),"
                f" {last['train_steps_per_s']:.0f} steps/s"
            )
        try:
            med = choose_medium(env, m)
            line += f", medium = step {med['step']} (norm {med['normalized_stochastic']:.1f})"
        except BuildError:
            line += ", medium not reached"
        built = [k for k in KINDS if (data / "minari" / dataset_id(env, k) / "manifest.json").is_file()]
        print(line + f"; datasets: {', '.join(built) or 'none'}")


if __name__ == "__main__":
    main()
