"""The Trajectory Transformer's own planner, in PyTorch: the speed reference of the Rust decoders.

    PYTHONPATH=models python -m tt.tt_planner --model DIR --horizon 5 --beam-width 32 \
        --n-expand 2 --context 5 --cdf-act 0.6 --threads 2 --reps 5 --json OUT.json

Reproduces TT's `beam_plan` (trajectory/search/core.py) and its `sample_n` / `sample` / `forward`
(trajectory/search/sampling.py) on `tt.model.GPT`'s full-window forward, cost included: every
sampled token is one forward pass over the whole (cropped) window, with no cache, and each layer
copies its attention probabilities as TT's attention does (`_attn_map`).

  * the prefix [1, T] is repeated `beam_width` times; each horizon step repeats the beams (and
    their reward rows) `n_expand` times, tiled, as `Tensor.repeat` does;
  * the window is cropped by whole transitions, so it never exceeds
    `min(block_size, max_context_transitions * D - 1)` tokens and always starts at an s^0 token;
  * action tokens are sampled one at a time from the last position's logits after TT's cdf filter
    (probabilities sorted ascending and summed; every logit whose probability is <= the largest
    sorted probability with cumulative sum below the threshold becomes -1000; when no cumulative
    sum is below it, the smallest probability is the one masked) and top-k (-inf below the k-th);
  * the reward and value tokens are sampled with k = 1 and their RAW softmax (before any filter)
    is kept; r_t and V_t are its expectations over the bin midpoints with the stop column dropped
    and no renormalisation (TT's `value_expectation`, through NumPy as TT does);
  * rewards[:, t] = r_t, rewards[:, t+1] = V_t, score = sum_i rewards[:, i] * discount^i, and
    `torch.topk` keeps `beam_width` candidates; observation tokens follow (k_obs = 1) except
    after the last step; the best beam's last `horizon` transitions are returned.

The random prefix (when no --prefix-json is given) is `context` transitions and one observation of
uniformly random bins, `numpy.random.default_rng(prefix_seed).integers(0, V, context * D + K)`.
Each timed planning step i (warm-up: i = 0) starts from `torch.manual_seed(seed + i)`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from .export import load_state
from .model import GPT

CDF_MASK_LOGIT = -1000.0  # TT's filter_cdf writes this, not -inf


@dataclass
class Settings:
    """TT's `beam_plan` arguments (names as in TT's plan config)."""

    horizon: int = 5
    beam_width: int = 32
    n_expand: int = 2
    max_context_transitions: int = 5
    cdf_act: float | None = 0.6
    k_act: int | None = None
    k_obs: int | None = 1
    cdf_obs: float | None = None
    k_rew: int | None = 1
    cdf_rew: float | None = None
    discount: float = 0.99


# ---- the pieces of TT's sampling.py ----


def crop_window(x: torch.Tensor, block_size: int, max_block: int | None, transition_dim: int) -> torch.Tensor:
    """TT's `forward` crop: drop whole transitions from the front until the window fits."""
    limit = min(block_size, max_block) if max_block else block_size
    excess = x.shape[1] - limit
    if excess <= 0:
        return x
    n_crop = -(-excess // transition_dim) * transition_dim  # round up to whole transitions
    return x[:, n_crop:]


def cdf_filter(logits: torch.Tensor, threshold: float) -> torch.Tensor:
    """TT's `filter_cdf`: mask (to -1000) every probability up to the one where the ascending
    cumulative sum last stays below `threshold`."""
    probs = logits.softmax(dim=-1)
    ascending, _ = torch.sort(probs, dim=-1)
    below = torch.cumsum(ascending, dim=-1) < threshold
    positions = torch.arange(logits.shape[-1], device=logits.device)
    # last position whose cumulative sum is below the threshold; 0 when there is none
    cut = torch.argmax(below * positions, dim=-1)
    cut_prob = ascending.gather(-1, cut.unsqueeze(-1))
    out = logits.clone()
    out[probs <= cut_prob] = CDF_MASK_LOGIT
    return out


def top_k_filter(logits: torch.Tensor, k: int) -> torch.Tensor:
    """TT's `top_k_logits`: -inf below the k-th largest logit of each row."""
    kth = torch.topk(logits, k).values[:, -1:]
    out = logits.clone()
    out[out < kth] = -float("inf")
    return out


def keep_attention_maps(model: GPT) -> list:
    """TT's attention keeps a copy of every layer's attention probabilities on each forward pass
    (`self._attn_map = att.clone()`); the same copy, taken where the probabilities enter the
    attention dropout, so the port pays TT's cost. Returns the hook handles."""

    def copy_map(module, inputs, _output):
        module.attn_map = inputs[0].clone()

    return [block.attn.attn_drop.register_forward_hook(copy_map) for block in model.blocks]


def last_logits(model: GPT, x: torch.Tensor, max_block: int | None, trace: list | None = None) -> torch.Tensor:
    """One full-window forward pass on the cropped window; logits [B, V+1] at its last position
    (divided by TT's sampling temperature, 1).

    trace, when given, receives (full length, cropped window, those logits) for each call."""
    model.eval()  # as TT's forward wrapper does on every call
    window = crop_window(x, model.cfg.block_size, max_block, model.transition_dim)
    logits = model(window)[:, -1] / 1.0
    if trace is not None:
        trace.append((x.shape[1], window.clone(), logits.clone()))
    return logits


def sample_token(model, x, max_block, top_k=None, cdf=None, trace=None):
    """TT's `sample` (temperature 1): one token per row [B, 1] and the raw softmax [B, V+1]."""
    logits = last_logits(model, x, max_block, trace)
    raw_probs = logits.softmax(dim=-1)
    if cdf is not None:
        logits = cdf_filter(logits, cdf)
    if top_k is not None:
        logits = top_k_filter(logits, top_k)
    return torch.multinomial(logits.softmax(dim=-1), num_samples=1), raw_probs


def sample_tokens(model, x, n, max_block, top_k=None, cdf=None, trace=None):
    """TT's `sample_n`: n tokens appended one at a time; raw softmax of each [B, n, V+1]."""
    probs = torch.zeros(x.shape[0], n, model.vocab_size + 1)
    for i in range(n):
        token, p = sample_token(model, x, max_block, top_k, cdf, trace)
        x = torch.cat((x, token), dim=1)
        probs[:, i] = p
    return x, probs


# ---- TT's core.py ----


def expectation(probs: torch.Tensor, midpoints: np.ndarray) -> torch.Tensor:
    """sum_i p_i * midpoint_i with the stop column dropped, not renormalised (TT's
    `QuantileDiscretizer.expectation`, computed in NumPy and returned as float32)."""
    p = probs[:, : midpoints.shape[0]].numpy()
    return torch.tensor(p @ midpoints, dtype=torch.float32)


def bin_midpoints(edges: np.ndarray) -> np.ndarray:
    """[D, V+1] edges -> [D, V] midpoints."""
    edges = np.asarray(edges, dtype=np.float64)
    return (edges[:, :-1] + edges[:, 1:]) / 2.0


def beam_plan(model: GPT, prefix: torch.Tensor, midpoints: np.ndarray, s: Settings, trace: list | None = None):
    """TT's `beam_plan` with its mean value function. prefix: [1, T] raw tokens ending in a whole
    observation; midpoints: [D, V]. Returns the best beam's last `horizon` transitions [H, D]."""
    hooks = keep_attention_maps(model)
    try:
        with torch.no_grad():
            return _search(model, prefix, midpoints[-2], midpoints[-1], s, trace)
    finally:
        for hook in hooks:
            hook.remove()


def _search(model: GPT, prefix, reward_mids, value_mids, s: Settings, trace):
    c = model.cfg
    d = c.transition_dim
    max_block = s.max_context_transitions * d - 1 if s.max_context_transitions else None
    x = prefix.repeat(s.beam_width, 1)
    rewards = torch.zeros(s.beam_width, s.horizon + 1)
    discounts = s.discount ** torch.arange(s.horizon + 1)
    for t in range(s.horizon):
        x = x.repeat(s.n_expand, 1)
        rewards = rewards.repeat(s.n_expand, 1)
        x, _ = sample_tokens(model, x, c.action_dim, max_block, s.k_act, s.cdf_act, trace)
        x, r_probs = sample_tokens(model, x, 2, max_block, s.k_rew, s.cdf_rew, trace)
        rewards[:, t] = expectation(r_probs[:, 0], reward_mids)
        rewards[:, t + 1] = expectation(r_probs[:, 1], value_mids)
        scores, keep = torch.topk((rewards * discounts).sum(dim=-1), s.beam_width)
        x, rewards = x[keep], rewards[keep]
        if t < s.horizon - 1:
            x, _ = sample_tokens(model, x, c.observation_dim, max_block, s.k_obs, s.cdf_obs, trace)
    plan = x.view(s.beam_width, -1, d)[:, -s.horizon :]
    return plan[scores.argmax()]


# ---- CLI ----


def load_model_dir(model_dir: Path) -> tuple[GPT, np.ndarray, float]:
    """The GPT of DIR/state.pt, the bin midpoints [D, V] and the discount of DIR/model.json."""
    state = model_dir / "state.pt"
    meta_path = model_dir / "model.json"
    for path in (state, meta_path):
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found (make it with tt.make_test_model or tt.train)")
    model = load_state(state)
    meta = json.loads(meta_path.read_text())
    edges = np.asarray(meta["bin_edges"], dtype=np.float64)
    c = model.cfg
    if edges.shape != (c.transition_dim, c.vocab_size + 1):
        want = [c.transition_dim, c.vocab_size + 1]
        raise ValueError(f"{meta_path}: bin_edges is {list(edges.shape)}, expected {want}")
    return model, bin_midpoints(edges), float(meta.get("discount", 0.99))


def random_prefix(cfg, context: int, seed: int) -> list[int]:
    """`context` transitions and one observation of uniformly random bins."""
    n = context * cfg.transition_dim + cfg.observation_dim
    return np.random.default_rng(seed).integers(0, cfg.vocab_size, n).tolist()


def read_prefix(path: Path, cfg) -> list[int]:
    """{"prefix": [tok, ...]}: raw tokens 0..V-1 ending in a whole observation."""
    obj = json.loads(path.read_text())
    tokens = obj.get("prefix") if isinstance(obj, dict) else None
    if not isinstance(tokens, list) or not tokens:
        raise ValueError(f'{path}: expected {{"prefix": [tok, ...]}} with at least one token')
    for i, tok in enumerate(tokens):
        if not isinstance(tok, int) or isinstance(tok, bool) or not 0 <= tok < cfg.vocab_size:
            raise ValueError(f"{path}: prefix[{i}] = {tok!r} is not a bin in 0..{cfg.vocab_size - 1}")
    d = cfg.transition_dim
    if len(tokens) % d != cfg.observation_dim:
        raise ValueError(
            f"{path}: {len(tokens)} tokens do not end in a whole observation "
            f"(length mod {d} must be {cfg.observation_dim})"
        )
    return tokens


def optional_float(text: str) -> float | None:
    if text.lower() == "none":
        return None
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not a cdf threshold in (0, 1] or none")
    return value


def time_plans(model, prefix, midpoints, settings, reps: int, seed: int):
    """One warm-up plan, then `reps` timed ones; (seconds per step, warm-up plan)."""
    x = torch.tensor([prefix], dtype=torch.int64)
    seconds, first = [], None
    for i in range(reps + 1):
        torch.manual_seed(seed + i)
        start = time.perf_counter()
        plan = beam_plan(model, x, midpoints, settings)
        elapsed = time.perf_counter() - start
        if i == 0:
            first = plan
        else:
            seconds.append(elapsed)
    return seconds, first


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="directory holding state.pt and model.json")
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--beam-width", type=int, default=32)
    p.add_argument("--n-expand", type=int, default=2)
    p.add_argument("--context", type=int, default=5, help="max_context_transitions")
    p.add_argument("--cdf-act", type=optional_float, default=0.6, help="a threshold, or none")
    p.add_argument("--k-act", type=int, default=None)
    p.add_argument("--k-obs", type=int, default=1)
    p.add_argument("--discount", type=float, default=None, help="default: model.json's")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--reps", type=int, default=5, help="timed planning steps after one warm-up")
    p.add_argument("--seed", type=int, default=0, help="torch seed of the warm-up; step i uses seed + i")
    p.add_argument("--prefix-seed", type=int, default=0)
    p.add_argument("--prefix-json", type=Path, default=None, help='{"prefix": [tok, ...]} instead of a random one')
    p.add_argument("--json", type=Path, default=None, help="write the timings here")
    args = p.parse_args(argv)
    for name in ("horizon", "beam_width", "n_expand", "context", "threads", "reps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    torch.set_num_threads(args.threads)
    try:
        model, midpoints, discount = load_model_dir(args.model)
        cfg = model.cfg
        if args.prefix_json:
            prefix = read_prefix(args.prefix_json, cfg)
        else:
            prefix = random_prefix(cfg, args.context, args.prefix_seed)
    except (OSError, ValueError, KeyError) as e:
        print(f"tt_planner: {e}", file=sys.stderr)
        return 2
    settings = Settings(
        horizon=args.horizon,
        beam_width=args.beam_width,
        n_expand=args.n_expand,
        max_context_transitions=args.context,
        cdf_act=args.cdf_act,
        k_act=args.k_act,
        k_obs=args.k_obs,
        discount=discount if args.discount is None else args.discount,
    )
    seconds, plan = time_plans(model, prefix, midpoints, settings, args.reps, args.seed)
    result = {
        "seconds_per_step": seconds,
        "median": statistics.median(seconds),
        "threads": args.threads,
        "settings": asdict(settings),
        "model": str(args.model),
        "prefix": "json" if args.prefix_json else f"random, seed {args.prefix_seed}",
        "prefix_tokens": len(prefix),
        "warmup_plan": plan.tolist(),
    }
    print(f"tt_planner: median {result['median']:.3f} s per planning step over {args.reps} ({args.threads} threads)")
    if args.json:
        args.json.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
