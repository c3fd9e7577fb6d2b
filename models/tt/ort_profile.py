"""Where a cached graph's time goes: ONNX Runtime's own profiler on an exported model.

Runs `decode.onnx` (or `extend.onnx`) of a model directory on random tokens and a random cache
of the given batch, capacity and position, first without the profiler (milliseconds per call,
best of 7 rounds of 20 calls), then with it (ONNX Runtime's per-node kernel times, summed per
operator type over 50 calls). The cache values do not change the work a graph does, only the
shapes do, so random inputs time what a planning step's calls cost.

    PYTHONPATH=models python -m tt.ort_profile --model models/hopper-medium-v5-xl \
        --batch 1 16 64 128 256 --capacity 79 --position 70 --threads 2
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _session(path: Path, threads: int, profile_dir: str | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.log_severity_level = 3
    if profile_dir is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(Path(profile_dir) / "ort")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def feed_for(session, meta: dict, batch: int, capacity: int, position: int, tokens: int, seed: int = 0):
    """Inputs for one call: `tokens` new tokens per row at `position` against a full cache."""
    heads, width, vocab = meta["n_head"], meta["n_embd"], meta["vocab_size"]
    rng = np.random.default_rng(seed)
    feed = {}
    for inp in session.get_inputs():
        if inp.name in ("token", "tokens"):
            t = 1 if inp.name == "token" else tokens
            feed[inp.name] = rng.integers(0, vocab, size=(batch, t)).astype(np.int64)
        elif inp.name == "position":
            feed[inp.name] = np.array([position], dtype=np.int64)
        else:
            shape = (batch, heads, capacity, width // heads)
            feed[inp.name] = rng.standard_normal(shape).astype(np.float32)
    return feed


def ms_per_call(session, feed: dict, rounds: int = 7, calls: int = 20) -> float:
    """Best of `rounds` rounds of `calls` calls, after 5 warm-up calls."""
    for _ in range(5):
        session.run(None, feed)
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            session.run(None, feed)
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e3


def op_shares(profile_file: str) -> dict[str, float]:
    """Each operator type's share of the summed kernel time in an ONNX Runtime profile."""
    per_op: collections.Counter = collections.Counter()
    for event in json.loads(Path(profile_file).read_text()):
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            per_op[event["args"]["op_name"]] += event["dur"]
    total = sum(per_op.values()) or 1
    return {op: us / total for op, us in per_op.most_common()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="an exported model directory")
    p.add_argument("--graph", choices=("decode", "extend"), default="decode")
    p.add_argument("--batch", type=int, nargs="+", default=[256])
    p.add_argument("--capacity", type=int, required=True, help="cache positions (the search's max window)")
    p.add_argument("--position", type=int, required=True, help="window position of the first new token")
    p.add_argument("--tokens", type=int, default=1, help="new tokens per row (extend only)")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads")
    p.add_argument("--top", type=int, default=10, help="operator types to list")
    args = p.parse_args(argv)
    meta = json.loads((args.model / "model.json").read_text())
    graph = args.model / f"{args.graph}.onnx"
    plain = _session(graph, args.threads, None)
    for batch in args.batch:
        feed = feed_for(plain, meta, batch, args.capacity, args.position, args.tokens)
        print(f"{args.graph} B={batch} C={args.capacity} position={args.position}: "
              f"{ms_per_call(plain, feed):.3f} ms per call, {args.threads} threads")
    batch = args.batch[-1]
    with tempfile.TemporaryDirectory() as tmp:
        profiled = _session(graph, args.threads, tmp)
        feed = feed_for(profiled, meta, batch, args.capacity, args.position, args.tokens)
        for _ in range(50):
            profiled.run(None, feed)
        shares = op_shares(profiled.end_profiling())
    print(f"kernel time per operator type at B={batch} (ONNX Runtime's profiler, 50 calls):")
    for op, share in list(shares.items())[: args.top]:
        print(f"  {op:24s} {100 * share:5.1f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
