"""How PBS's portfolios differ while a HalfCheetah runs and once it has stalled, from the
records of `pbs run` that carry the portfolio series (`portfolio_mu_sigma_corr`,
`predicted_return`, `best_predicted_return`; records written since they were added).

Per decoder variant, over its episodes' planning steps split at the stall step of
`data.stalls` (the whole episode counts as running when it never stalls): the mean
across-candidate correlation of mu and sigma, and the mean gap between the best final beam's
predicted return and the executed plan's (what `select` gave up; zero for TT's rule).

Run from `models/`:
    python -m data.stall_portfolios --records ../results/pbs-select --dataset-label halfcheetah-medium-expert
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from data.stalls import iter_records, stall_step

SERIES = ("reward", "portfolio_mu_sigma_corr", "predicted_return", "best_predicted_return")


def split(series: dict) -> dict:
    """Running and stalled parts of one episode: corr and gap arrays of each."""
    reward = np.asarray(series["reward"], dtype=float)
    corr = np.asarray(series["portfolio_mu_sigma_corr"], dtype=float)
    if "portfolio_mu_sigma_corr_step" in series:
        # Records since the step series: place each entry at its step (NaN where undefined).
        at = np.asarray(series["portfolio_mu_sigma_corr_step"], dtype=int)
        placed = np.full(len(reward), np.nan)
        placed[at] = corr
        corr = placed
    gap = (np.asarray(series["best_predicted_return"], dtype=float)
           - np.asarray(series["predicted_return"], dtype=float))
    n = min(len(reward), len(corr), len(gap))
    s = stall_step(reward)
    cut = n if s is None else min(s, n)
    return {"stall": s, "running": (corr[:cut], gap[:cut]), "stalled": (corr[cut:n], gap[cut:n])}


def summarize(episodes: list[dict]) -> dict:
    """Episodes, stalled count, and mean corr / gap over running and stalled steps."""
    parts = [split(e) for e in episodes]
    out = {"episodes": len(parts), "stalled_episodes": sum(p["stall"] is not None for p in parts)}
    for phase in ("running", "stalled"):
        corr = np.concatenate([p[phase][0] for p in parts]) if parts else np.array([])
        gap = np.concatenate([p[phase][1] for p in parts]) if parts else np.array([])
        out[phase] = {
            "steps": len(corr),
            "corr": float(np.nanmean(corr)) if len(corr) else None,
            "gap": float(gap.mean()) if len(gap) else None,
        }
    return out


def records_series(results: Path, dataset: str | None) -> dict:
    """Per-variant series of the records that carry every series in SERIES."""
    out = defaultdict(dict)
    for r in iter_records(results, dataset):
        s = r.get("series", {})
        if all(k in s for k in SERIES):
            out[r["variant"]][r["run_id"]] = s
    return {k: list(v.values()) for k, v in out.items()}


def fmt(x: float | None, digits: int) -> str:
    """`x` to `digits` places, empty when missing."""
    return "" if x is None else f"{x:.{digits}f}"


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point: one markdown row per decoder variant."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--records", type=Path, required=True, help="results directory of `pbs run`")
    p.add_argument("--dataset-label", help="only records of this dataset row")
    a = p.parse_args(argv)
    rows = records_series(a.records, a.dataset_label)
    if not rows:
        p.error(f"{a.records}: no records with the portfolio series {', '.join(SERIES)}")
    print("| decoder | episodes | stalled | running steps | corr(mu, sigma) running | gap running "
          "| stalled steps | corr(mu, sigma) stalled | gap stalled |")
    print("|---|---|---|---|---|---|---|---|---|")
    for variant, eps in sorted(rows.items()):
        s = summarize(eps)
        r, t = s["running"], s["stalled"]
        print(f"| {variant} | {s['episodes']} | {s['stalled_episodes']} | {r['steps']} | {fmt(r['corr'], 2)} "
              f"| {fmt(r['gap'], 1)} | {t['steps']} | {fmt(t['corr'], 2)} | {fmt(t['gap'], 1)} |")


if __name__ == "__main__":
    main()
