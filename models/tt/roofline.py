"""The machine's limits at a TT model's shapes: fp32 matrix-product rates and copy bandwidth.

The planning benchmark (`cargo bench --bench decoders`) divides the FLOPs and cache bytes a
planning step must compute and read by these rates to get its floor, so they are measured in
the same run, with the same thread count, at the shapes the model multiplies:

- `rows x E` against `E x E` (query, key, value, attention projection), `E x 4E` and `4E x E`
  (the MLP) and `E x (V + 1)` (the output head), for the row counts of a cached step (a beam
  batch) and of a forward pass (a batch of windows);
- a copy of `--copy-mb` megabytes (the cache a step reads is larger than the caches).

Each product is timed with PyTorch (MKL/oneDNN) and with NumPy (OpenBLAS) and the faster is
kept: the floor is the machine's, not one library's (MKL is slow on some non-Intel CPUs).

    python -m tt.roofline --embd 128 --vocab 100 --threads 2 --rows 64 4096 --json OUT.json

Prints and writes {"threads", "copy_gb_per_s", "matmul_gflop_per_s": {rows: {shape: rate}}}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def best_seconds(fn, reps: int) -> float:
    """Least time of `reps` calls after one warm-up: the least disturbed run on a shared machine."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def matmul_rate(rows: int, k: int, n: int, reps: int) -> float:
    """GFLOP/s of `[rows, k] @ [k, n]` in fp32, the faster of PyTorch and NumPy, repeated so
    one timing lasts a few ms."""
    import numpy as np
    import torch

    rng = np.random.default_rng(0)
    a = rng.standard_normal((rows, k), dtype=np.float32)
    b = rng.standard_normal((k, n), dtype=np.float32)
    out = np.empty((rows, n), dtype=np.float32)
    ta, tb, tout = torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(out.copy())
    inner = max(1, int(2e8 // (2 * rows * k * n)))

    def run_torch():
        for _ in range(inner):
            torch.mm(ta, tb, out=tout)

    def run_numpy():
        for _ in range(inner):
            np.matmul(a, b, out=out)

    best = min(best_seconds(run_torch, reps), best_seconds(run_numpy, reps))
    return 2 * rows * k * n * inner / best / 1e9


def copy_rate(megabytes: int, reps: int) -> float:
    """GB/s of copying a `megabytes` fp32 buffer into another (bytes read + written / 2)."""
    import torch

    src = torch.randn(megabytes * (1 << 20) // 4)
    dst = torch.empty_like(src)
    return src.numel() * 4 / best_seconds(lambda: dst.copy_(src), reps) / 1e9


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--embd", type=int, required=True, help="model width E")
    p.add_argument("--vocab", type=int, required=True, help="bins per dimension V")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rows", type=int, nargs="+", default=[64, 4096])
    p.add_argument("--copy-mb", type=int, default=256)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--json", help="write the rates here too")
    args = p.parse_args(argv)
    if "numpy" in sys.modules:
        raise SystemExit("tt.roofline: NumPy was imported before its thread count could be set")
    os.environ["OPENBLAS_NUM_THREADS"] = str(args.threads)
    import torch

    torch.set_num_threads(args.threads)
    e, v1 = args.embd, args.vocab + 1
    shapes = {"E,E": (e, e), "E,4E": (e, 4 * e), "4E,E": (4 * e, e), "E,V+1": (e, v1)}
    rates = {
        str(rows): {name: matmul_rate(rows, k, n, args.reps) for name, (k, n) in shapes.items()}
        for rows in args.rows
    }
    out = {
        "threads": args.threads,
        "embd": e,
        "vocab": args.vocab,
        "copy_gb_per_s": copy_rate(args.copy_mb, args.reps),
        "matmul_gflop_per_s": rates,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
