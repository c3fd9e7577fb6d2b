"""Summarise the portfolios PBS solved, from a `pbs run` log written with
`RUST_LOG=decoders::pbs=debug` (one `portfolio step=.. mu=[..] sigma=[..] weights=[..]` line
per planning step; a plan starts at `step=0`). Per portfolio: the candidates' mu and sigma
ranges, the across-candidate std of mu and of sigma^2, the correlation of mu and sigma, the
portfolio effective size 1 / sum w^2, the largest weights with their (mu, sigma), and the weight
of the highest-mu candidate. Run one episode per log (several threads interleave their lines).

Run from `models/`:
    RUST_LOG=decoders::pbs=debug pbs run ONE_EPISODE.toml --threads 1 2> pbs.log
    python -m data.portfolio_log pbs.log --plans 1
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass

import numpy as np

_STEP = re.compile(r"\bportfolio\b.*?\bstep=(\d+)")


@dataclass
class Portfolio:
    plan: int
    step: int
    mu: np.ndarray
    sigma: np.ndarray
    weights: np.ndarray


def _array(line: str, name: str) -> np.ndarray:
    m = re.search(rf"\b{name}=\[([^\]]*)\]", line)
    if m is None:
        raise ValueError(f"portfolio line without {name}=[...]: {line[:120]}")
    return np.array([float(x) for x in m.group(1).split(",") if x.strip()])


def parse(lines) -> list[Portfolio]:
    """The portfolios in log `lines`, numbered by plan (a new plan at each `step=0`)."""
    out, plan = [], -1
    for line in lines:
        m = _STEP.search(line)
        if m is None or "mu=[" not in line:
            continue
        step = int(m.group(1))
        if step == 0:
            plan += 1
        out.append(Portfolio(max(plan, 0), step, _array(line, "mu"), _array(line, "sigma"),
                             _array(line, "weights")))
    return out


def summary(p: Portfolio, top: int = 3) -> dict:
    """What decided one portfolio's weights."""
    order = np.argsort(-p.weights)
    best = int(np.argmax(p.mu))
    corr = (float(np.corrcoef(p.mu, p.sigma)[0, 1])
            if len(p.mu) > 1 and p.mu.std() > 0 and p.sigma.std() > 0 else float("nan"))
    return {
        "plan": p.plan, "step": p.step, "n": len(p.mu),
        "mu": (float(p.mu.min()), float(p.mu.max())), "sd_mu": float(p.mu.std()),
        "sigma": (float(p.sigma.min()), float(p.sigma.max())),
        "sd_var": float((p.sigma ** 2).std()), "corr": corr,
        "effective_size": float(1.0 / np.sum(p.weights ** 2)),
        "top": [(float(p.weights[i]), float(p.mu[i]), float(p.sigma[i])) for i in order[:top]],
        "best_mu_weight": float(p.weights[best]), "held_mu": float(p.weights @ p.mu),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a pbs run log with RUST_LOG=decoders::pbs=debug")
    ap.add_argument("--plans", type=int, default=1, help="how many plans to show (default 1)")
    args = ap.parse_args(argv)
    with open(args.log, encoding="utf-8") as f:
        portfolios = [p for p in parse(f) if p.plan < args.plans]
    if not portfolios:
        ap.error(f"{args.log}: no portfolio lines (was it run with RUST_LOG=decoders::pbs=debug?)")
    for p in portfolios:
        s = summary(p)
        top = ", ".join(f"{w:.3f} ({m:.1f}, {sg:.1f})" for w, m, sg in s["top"])
        print(f"plan {s['plan']} step {s['step']}: n {s['n']}, mu {s['mu'][0]:.1f}..{s['mu'][1]:.1f} "
              f"(sd {s['sd_mu']:.1f}), sigma {s['sigma'][0]:.1f}..{s['sigma'][1]:.1f} "
              f"(sd of sigma^2 {s['sd_var']:.0f}), corr(mu, sigma) {s['corr']:.2f}, "
              f"effective size {s['effective_size']:.1f}")
        print(f"    largest weights, w (mu, sigma): {top}; highest-mu candidate's weight "
              f"{s['best_mu_weight']:.3f}; w'mu {s['held_mu']:.1f}")


if __name__ == "__main__":
    main()
