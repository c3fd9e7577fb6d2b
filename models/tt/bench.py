"""Time one optimisation step of each training preset (random tokens, TT's loss) and print a table.

    PYTHONPATH=models python -m tt.bench [--obs-dim 17 --act-dim 6 --steps 3 --device cpu]

Used to size the presets: a run of the preset takes about (steps) x (seconds per step).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from .model import GPT
from .train import PRESETS, make_optimizer, model_config


def step_seconds(name: str, obs_dim: int, act_dim: int, steps: int, device: str) -> float:
    cfg = PRESETS[name]
    torch.manual_seed(0)
    model = GPT(model_config(cfg, obs_dim, act_dim)).to(device).train()
    opt = make_optimizer(model, cfg)
    t = model.cfg.block_size
    x = torch.randint(0, cfg.vocab_size, (cfg.batch_size, t), device=device)
    y = torch.randint(0, cfg.vocab_size, (cfg.batch_size, t), device=device)
    mask = torch.ones(cfg.batch_size, t, device=device)
    times = []
    for _ in range(steps + 1):  # the first step warms up allocators and kernels
        start = time.perf_counter()
        loss = model.loss(x, y, mask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])


def onnx_ms(model_dir: str, batch: int, window: int, threads: int, reps: int) -> tuple[float, float]:
    """Milliseconds per prefill of `window` tokens and per decode step (cache capacity = block)."""
    import json
    from pathlib import Path

    import numpy as np
    import onnxruntime as ort

    meta = json.loads((Path(model_dir) / "model.json").read_text())
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.log_severity_level = 3
    pre = ort.InferenceSession(str(Path(model_dir) / "prefill.onnx"), opts, providers=["CPUExecutionProvider"])
    dec = ort.InferenceSession(str(Path(model_dir) / "decode.onnx"), opts, providers=["CPUExecutionProvider"])
    tokens = np.random.default_rng(0).integers(0, meta["vocab_size"], (batch, window))
    hd = meta["n_embd"] // meta["n_head"]
    shape = (batch, meta["n_head"], meta["block_size"], hd)
    caches = {i.name: np.zeros(shape, np.float32) for i in dec.get_inputs() if i.name.startswith("cache_")}

    def timed(f, n):
        f()
        start = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - start) / n * 1e3

    prefill = timed(lambda: pre.run(None, {"tokens": tokens}), reps)
    feed = {"token": tokens[:, :1], "position": np.array([window]), **caches}
    decode = timed(lambda: dec.run(None, feed), 4 * reps)
    return prefill, decode


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obs-dim", type=int, default=17)
    p.add_argument("--act-dim", type=int, default=6)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--presets", nargs="*", default=sorted(PRESETS), help="none: only the ONNX timings")
    p.add_argument("--onnx", help="also time this exported model directory with ONNX Runtime")
    p.add_argument("--batch", type=int, default=64, help="rows for the ONNX timings")
    p.add_argument("--window", type=int, default=124, help="prefill length for the ONNX timings")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads")
    p.add_argument("--torch-threads", type=int, help="torch intra-op threads for the training steps")
    args = p.parse_args(argv)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    if args.onnx:
        pre, dec = onnx_ms(args.onnx, args.batch, args.window, args.threads, args.steps)
        print(f"onnx {args.onnx}: B = {args.batch}, {args.threads} threads: prefill T = {args.window} "
              f"{pre:.1f} ms, decode step {dec:.1f} ms")
        if not args.presets:
            return 0
    print(f"threads {torch.get_num_threads()}, device {args.device}, D = {args.obs_dim + args.act_dim + 2}")
    print(f"{'preset':<9}{'layers x embd':>13} {'batch':>6} {'block':>6} {'s/step':>8} {'steps/run':>10} {'run (h)':>8}")
    for name in args.presets:
        cfg = PRESETS[name]
        sec = step_seconds(name, args.obs_dim, args.act_dim, args.steps, args.device)
        block = cfg.seq_len * (args.obs_dim + args.act_dim + 2) - 1
        # the paper preset's step count depends on the dataset: shown for 1M windows (TT's rule: 50 epochs)
        steps = cfg.epochs * cfg.steps_per_epoch if cfg.epochs and cfg.steps_per_epoch else 50 * (10**6 // cfg.batch_size)
        print(f"{name:<9}{f'{cfg.n_layer} x {cfg.n_embd}':>13} {cfg.batch_size:>6} {block:>6} {sec:>8.3f} {steps:>10} {steps * sec / 3600:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
