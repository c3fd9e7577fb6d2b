"""Time one decode step of exported models and list ONNX Runtime's profiler totals per op.

    PYTHONPATH=models .venv/bin/python -m tt.decode_bench DIR [DIR ...] [--batch 64 --position 100]

Reads format 1 (stacked caches in, whole cache out) and format 2 (per-layer caches in, new slot
out, written here into the host's buffer as crates/tt-model does), so an old and a new export can
be compared in one process. Directories are timed in the order given.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort


def _session(model_dir: Path, threads: int, profile_prefix: str | None):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.log_severity_level = 3
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")  # the Rust default
    if profile_prefix:
        opts.enable_profiling = True
        opts.profile_file_prefix = profile_prefix
    return ort.InferenceSession(str(model_dir / "decode.onnx"), opts, providers=["CPUExecutionProvider"])


def _stepper(session, meta: dict, batch: int, position: int):
    n_layer, heads, cap = meta["n_layer"], meta["n_head"], meta["block_size"]
    hd = meta["n_embd"] // heads
    rng = np.random.default_rng(0)
    ck = rng.random((n_layer, batch, heads, cap, hd), dtype=np.float32)
    cv = ck.copy()
    feed = {"token": np.zeros((batch, 1), np.int64), "position": np.array([position], np.int64)}
    if meta["format_version"] == 1:
        feed.update(cache_keys=ck, cache_values=cv)
        return lambda: session.run(None, feed)
    for layer in range(n_layer):
        feed[f"cache_keys_{layer}"] = ck[layer]
        feed[f"cache_values_{layer}"] = cv[layer]

    def step():
        _, nk, nv = session.run(None, feed)
        ck[:, :, :, position : position + 1] = nk
        cv[:, :, :, position : position + 1] = nv

    return step


def measure(model_dir: Path, batch: int, position: int, threads: int, reps: int) -> tuple[float, dict]:
    """Median ms per step (unprofiled), and ms per step by op type from a separate profiled run."""
    meta = json.loads((model_dir / "model.json").read_text())
    step = _stepper(_session(model_dir, threads, None), meta, batch, position)
    step()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        step()
        times.append((time.perf_counter() - start) * 1e3)
    with tempfile.TemporaryDirectory() as tmp:
        session = _session(model_dir, threads, f"{tmp}/decode")
        step = _stepper(session, meta, batch, position)
        for _ in range(reps):
            step()
        events = json.loads(Path(session.end_profiling()).read_text())
    per_op = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            per_op[e["args"]["op_name"]] += e["dur"] / 1e3 / reps
    return statistics.median(times), dict(per_op.most_common())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("models", nargs="+", type=Path)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--position", type=int, default=100)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--reps", type=int, default=20)
    args = p.parse_args(argv)
    print(f"decode step: B = {args.batch}, position {args.position}, capacity = block, {args.threads} threads")
    for d in args.models:
        version = json.loads((d / "model.json").read_text())["format_version"]
        ms, per_op = measure(d, args.batch, args.position, args.threads, args.reps)
        top = ", ".join(f"{k} {v:.2f}" for k, v in list(per_op.items())[:6])
        print(f"{d} (format {version}): {ms:.2f} ms median; profiler ms/step: {top}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
