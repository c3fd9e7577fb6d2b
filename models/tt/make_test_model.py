"""Write a randomly initialised TT (deterministic from the seed) in the exported format.

Used by the Rust tests and benchmarks as a real ONNX model with known PyTorch reference:
    PYTHONPATH=models python -m tt.make_test_model --out DIR --observation-dim 3 --action-dim 2 \
        --vocab 10 --layers 2 --heads 2 --embd 32 --seed 0
DIR receives model.json, prefill.onnx, decode.onnx, extend.onnx and state.pt (state_dict + config).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from .export import export_model, save_state
from .model import GPT, GPTConfig


def synthetic_edges(rng: np.random.Generator, dims: int, vocab: int) -> np.ndarray:
    """Sorted random edges per dimension, strictly increasing (distinct midpoints per bin)."""
    steps = rng.uniform(0.1, 1.0, size=(dims, vocab + 1))
    edges = np.cumsum(steps, axis=1)
    return edges - edges.mean(axis=1, keepdims=True)


def build(args) -> GPT:
    d = args.observation_dim + args.action_dim + 2
    block = args.block_size or 10 * d - 1
    cfg = GPTConfig(
        vocab_size=args.vocab,
        observation_dim=args.observation_dim,
        action_dim=args.action_dim,
        block_size=block,
        n_layer=args.layers,
        n_head=args.heads,
        n_embd=args.embd,
    )
    torch.manual_seed(args.seed)
    model = GPT(cfg).eval()
    # TT initialises pos_emb at zero; a random model should still depend on position
    with torch.no_grad():
        model.pos_emb.normal_(0.0, 0.02)
    return model


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--observation-dim", type=int, required=True)
    p.add_argument("--action-dim", type=int, required=True)
    p.add_argument("--vocab", type=int, default=100)
    p.add_argument("--layers", type=int, default=4)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--embd", type=int, default=128)
    p.add_argument("--block-size", type=int, default=None, help="default 10*D - 1 (TT)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--discount", type=float, default=0.99)
    args = p.parse_args(argv)
    for name in ("observation_dim", "action_dim", "vocab", "layers", "heads", "embd", "block_size"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.embd % args.heads:
        p.error(f"--embd ({args.embd}) must be divisible by --heads ({args.heads})")

    model = build(args)
    edges = synthetic_edges(np.random.default_rng(args.seed), model.cfg.transition_dim, args.vocab)
    args.out.mkdir(parents=True, exist_ok=True)
    save_state(model, args.out / "state.pt", bin_edges=edges)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_model(
            model,
            args.out,
            edges,
            name=f"test-model-k{args.observation_dim}-m{args.action_dim}-seed{args.seed}",
            discount=args.discount,
            training={"kind": "random-init", "seed": args.seed},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
