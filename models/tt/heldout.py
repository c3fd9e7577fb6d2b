"""Held-out prediction quality of a trained model, per token group.

    PYTHONPATH=models python -m tt.heldout --model DIR --dataset PATH [--max-windows 4096] [--json OUT]

The training objective mixes four groups (observation, action, reward and value tokens, weighted
1/5/1/1), so one held-out loss hides which part of the model is weak. This prints, per group, the
mean cross-entropy (nats per token), the top-1 accuracy, and the mean distance in bins between the
most likely token and the true one, on the held-out episodes recorded in DIR/state.pt.

With `--behaviour-policy NPZ` (the SAC actor that generated the data, models/policies/<env>/),
it also prints the action cross-entropy of that policy itself on the same tokens: the squashed
Gaussian's probability of each recorded action's bin. A model of the data cannot beat it on
average (the actions were sampled from it), so model CE - behaviour CE is how far the action
model is from the best possible one. A dataset made by several policies (medium-expert: the
medium episodes, then the expert ones) takes one `NPZ@FIRST` per policy, FIRST the index of the
first dataset episode that policy generated (up to the next one's FIRST):

    --behaviour-policy models/policies/halfcheetah/medium.npz@0 models/policies/halfcheetah/expert.npz@200
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from .calibrate import CalibrationError, load_heldout
from .discretizer import QuantileDiscretizer

GROUPS = ("observation", "action", "reward", "value")


def group_of_target(model, t: int) -> np.ndarray:
    """Group index (into GROUPS) of the token each of positions 0..t-1 predicts (position i
    predicts token i+1, whose dimension is (i+1) mod D)."""
    c = model.cfg
    dim = (np.arange(t) + 1) % model.transition_dim
    return np.select([dim < c.observation_dim, dim < c.observation_dim + c.action_dim,
                      dim == model.transition_dim - 2], [0, 1, 2], default=3)


@torch.no_grad()
def heldout_quality(model, windows, batch: int = 64) -> dict[str, dict[str, float]]:
    """Per group: tokens, cross-entropy, top-1 accuracy, mean |argmax - truth| in bins.

    Tokens and cross-entropy cover every position the training loss counts (a window's first
    stop token included); top-1 and bin error only the real (non-stop) targets."""
    model.eval()
    v = model.vocab_size
    sums = {g: np.zeros(5) for g in GROUPS}  # n, ce, real n, correct, bin distance
    for i in range(0, len(windows), batch):
        x, y, m = windows.batch(np.arange(i, min(i + batch, len(windows))))
        logits = model(torch.as_tensor(x))
        ce = torch.nn.functional.cross_entropy(logits.transpose(1, 2), torch.as_tensor(y), reduction="none").numpy()
        pred = logits.argmax(-1).numpy()
        groups = group_of_target(model, x.shape[1])
        for gi, g in enumerate(GROUPS):
            sel = (groups[None, :] == gi) & (m > 0)
            real = sel & (y < v)
            sums[g] += [sel.sum(), ce[sel].sum(), real.sum(), (pred[real] == y[real]).sum(),
                        np.abs(pred[real] - y[real]).sum()]
    return {g: {"tokens": int(s[0]), "cross_entropy": s[1] / s[0], "top1": s[3] / max(s[2], 1),
                "bin_error": s[4] / max(s[2], 1)} for g, s in sums.items() if s[0] > 0}


def behaviour_action_ce(actor, episodes, disc: QuantileDiscretizer, obs_dim: int) -> dict[str, float]:
    """Mean -log P(recorded action bin | observation) under the behaviour policy, per action
    token of `episodes` (each transition once), and that policy's mean entropy over the bins."""
    obs = np.concatenate([ep["observations"] for ep in episodes]).astype(np.float64)
    act = np.concatenate([ep["actions"] for ep in episodes]).astype(np.float64)
    act_dims = list(range(obs_dim, obs_dim + act.shape[1]))
    tokens = disc.discretize(act, act_dims)  # [N, M]
    mean, std = actor.distribution(obs)
    # bin k of dim j is [edge_k, edge_k+1) with the outer bins open; map edges to pre-tanh space
    edges = disc.edges[:, act_dims]  # [V+1, M]
    y = 2.0 * (edges - actor.low) / (actor.high - actor.low) - 1.0
    u = np.arctanh(np.clip(y, -1.0 + 1e-12, 1.0 - 1e-12))
    u[0], u[-1] = -np.inf, np.inf
    z = (torch.as_tensor(u[None]) - torch.as_tensor(mean[:, None])) / torch.as_tensor(std[:, None])
    cdf = torch.special.ndtr(z).numpy()  # [N, V+1, M]
    probs = np.clip(np.diff(cdf, axis=1), 1e-12, None)  # [N, V, M]
    p_true = np.take_along_axis(probs, tokens[:, None, :], axis=1)[:, 0, :]
    entropy = -(probs * np.log(probs)).sum(axis=1)
    return {"tokens": int(tokens.size), "cross_entropy": float(-np.log(p_true).mean()),
            "entropy": float(entropy.mean())}


def parse_behaviour(specs: list[str]) -> list[tuple[Path, int]]:
    """`NPZ` or `NPZ@FIRST` entries as (path, first episode index), sorted; the first must start
    at episode 0 (every episode then has a policy)."""
    out = []
    for spec in specs:
        path, sep, first = spec.rpartition("@")
        if not sep:
            path, first = spec, "0"
        try:
            k = int(first)
        except ValueError:
            raise ValueError(f"--behaviour-policy {spec!r}: FIRST must be an episode index, got {first!r}") from None
        if k < 0:
            raise ValueError(f"--behaviour-policy {spec!r}: FIRST must be >= 0")
        out.append((Path(path), k))
    out.sort(key=lambda e: e[1])
    firsts = [k for _, k in out]
    if firsts[0] != 0 or len(set(firsts)) != len(firsts):
        raise ValueError(f"--behaviour-policy: the FIRST indices {firsts} must start at 0 and differ")
    return out


def policy_of_episodes(policies: list[tuple[Path, int]], indices: list[int]) -> list[int]:
    """For each dataset episode index, the position in `policies` of the policy that made it."""
    firsts = np.array([k for _, k in policies])
    return [int(np.searchsorted(firsts, i, side="right") - 1) for i in indices]


def mixed_behaviour_action_ce(actors, which: list[int], episodes, disc, obs_dim: int) -> dict[str, float]:
    """behaviour_action_ce with episode e scored by actors[which[e]], pooled over tokens."""
    parts = []
    for a, actor in enumerate(actors):
        mine = [ep for ep, w in zip(episodes, which) if w == a]
        if mine:
            parts.append(behaviour_action_ce(actor, mine, disc, obs_dim))
    n = sum(p["tokens"] for p in parts)
    return {"tokens": n, "cross_entropy": sum(p["cross_entropy"] * p["tokens"] for p in parts) / n,
            "entropy": sum(p["entropy"] * p["tokens"] for p in parts) / n}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="trained model directory (state.pt)")
    p.add_argument("--dataset", type=Path, required=True, help="the dataset the model was trained on")
    p.add_argument("--max-windows", type=int, default=4096, help="held-out windows used (evenly spaced)")
    p.add_argument("--json", type=Path, help="also write the table here")
    p.add_argument("--behaviour-policy", nargs="+", metavar="NPZ[@FIRST]",
                   help="the data's SAC actor(s) (.npz): their own action CE (FIRST: first episode per policy)")
    args = p.parse_args(argv)
    try:
        policies = parse_behaviour(args.behaviour_policy) if args.behaviour_policy else []
        model, held, indices, disc, windows = load_heldout(args.model, args.dataset, args.max_windows)
    except (CalibrationError, ValueError) as e:
        p.error(str(e))
    table = heldout_quality(model, windows)
    print(f"{args.model}: {len(windows)} held-out windows")
    print(f"{'group':<12} {'tokens':>8} {'CE (nats)':>10} {'top-1':>7} {'bin error':>10}")
    for g, r in table.items():
        print(f"{g:<12} {r['tokens']:>8} {r['cross_entropy']:>10.3f} {r['top1']:>7.3f} {r['bin_error']:>10.2f}")
    if policies:
        from data.actor import ActorFileError, NumpyActor

        try:
            actors = [NumpyActor.load(path) for path, _ in policies]
        except ActorFileError as e:
            p.error(str(e))
        which = policy_of_episodes(policies, indices)
        floor = mixed_behaviour_action_ce(actors, which, held, disc, model.cfg.observation_dim)
        table["behaviour_action"] = floor
        print(f"behaviour policy on the same episodes' action tokens (each once): CE {floor['cross_entropy']:.3f} "
              f"nats, entropy {floor['entropy']:.3f} ({floor['tokens']} tokens)")
    if args.json:
        args.json.write_text(json.dumps(table, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
