"""Count HalfCheetah episodes that end stalled for good (the cheetah flips onto its back: reward
drops to about -0.2 per step, the control cost, and stays there; a running medium policy makes
4-6 per step).

An episode is stalled from the first 100-step block after which every block, to the end, has a
mean reward below 0.5 (the last partial block counts if it is at least half a block); episodes
shorter than one block are never stalled. Works on a dataset (Minari or D4RL layout) and on the
records of `pbs run` (their `reward` series), so the behaviour policy and each decoder are
measured by the same rule.

Run from `models/`:
    python -m data.stalls --dataset ../data/minari/pbs/halfcheetah/medium-v0
    python -m data.stalls --records ../results/paper --dataset-label halfcheetah-medium
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

BLOCK, LOW = 100, 0.5


def stall_step(rewards, block: int = BLOCK, low: float = LOW) -> int | None:
    """Start of the trailing run of blocks whose mean reward is below `low`, or None."""
    r = np.asarray(rewards, dtype=float)
    starts = [s for s in range(0, len(r), block) if len(r) - s >= block // 2]
    if len(r) < block or not starts:
        return None
    stall = None
    for start in reversed(starts):
        if r[start:start + block].mean() >= low:
            break
        stall = start
    return stall


def summarize(episodes: list) -> dict:
    """Episodes, stalled count and the median stall step of a list of reward arrays."""
    steps = [s for s in (stall_step(r) for r in episodes) if s is not None]
    return {
        "episodes": len(episodes),
        "stalled": len(steps),
        "median_stall_step": float(np.median(steps)) if steps else None,
    }


def dataset_rewards(path: Path) -> list:
    """Per-episode rewards of a Minari dataset directory or D4RL HDF5 file."""
    from data.reader import load

    # every row of the data counts, an incomplete last D4RL episode included
    return [e["rewards"] for e in load(path, drop_incomplete=False)]


def iter_records(results: Path, dataset: str | None):
    """The records under `results/records/` (of one dataset row when `dataset` is given)."""
    for f in sorted((results / "records").glob("*.jsonl")):
        for line in f.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line of a killed run
            if not dataset or r["dataset"] == dataset:
                yield r


def records_rewards(results: Path, dataset: str | None) -> dict:
    """Per-decoder-variant reward series of the records under `results/records/`."""
    out = defaultdict(dict)
    for r in iter_records(results, dataset):
        if "reward" in r.get("series", {}):
            out[r["variant"]][r["run_id"]] = r["series"]["reward"]
    return {k: list(v.values()) for k, v in out.items()}


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point: one markdown row per source."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, help="Minari dataset directory or D4RL HDF5 file")
    p.add_argument("--records", type=Path, help="results directory of `pbs run`")
    p.add_argument("--dataset-label", help="only records of this dataset row")
    a = p.parse_args(argv)
    if not a.dataset and not a.records:
        p.error("give --dataset and/or --records")
    print("| source | episodes | stalled | median stall step |")
    print("|---|---|---|---|")
    rows = []
    if a.dataset:
        rows.append((f"dataset {a.dataset.name}", summarize(dataset_rewards(a.dataset))))
    if a.records:
        for variant, eps in sorted(records_rewards(a.records, a.dataset_label).items()):
            rows.append((variant, summarize(eps)))
    for name, s in rows:
        med = "" if s["median_stall_step"] is None else f"{s['median_stall_step']:.0f}"
        print(f"| {name} | {s['episodes']} | {s['stalled']} | {med} |")


if __name__ == "__main__":
    main()
