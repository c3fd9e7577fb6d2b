"""Temperature scaling (Guo et al. 2017) of the reward and value heads on held-out windows.

    PYTHONPATH=models python -m tt.calibrate --model DIR --dataset PATH

DIR is a trained model directory (state.pt from tt.train, with its held-out episode list). For
each head one scalar T > 0 minimises the held-out NLL of softmax(logits / T); the expected
calibration error (top-1 confidence, 15 equal-width bins) is reported before and after.
The temperatures are written into DIR/model.json (`temperature`) and DIR/calibration.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from .dataset import TRAINING_DROP_INCOMPLETE, load_episodes, make_windows
from .discretizer import QuantileDiscretizer
from .export import load_state

log = logging.getLogger("tt.calibrate")

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


class CalibrationError(ValueError):
    """Calibration is impossible with the given data (no labels, mismatched shapes)."""


def _log_softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


def nll(logits: np.ndarray, labels: np.ndarray, temperature: float = 1.0) -> float:
    """Mean negative log-likelihood of the labels under softmax(logits / temperature)."""
    lp = _log_softmax(np.asarray(logits, np.float64) / temperature)
    return float(-lp[np.arange(len(labels)), labels].mean())


def ece(logits: np.ndarray, labels: np.ndarray, temperature: float = 1.0, n_bins: int = 15) -> float:
    """Expected calibration error of the top-1 prediction (Guo et al. 2017, equal-width bins)."""
    p = np.exp(_log_softmax(np.asarray(logits, np.float64) / temperature))
    conf, pred = p.max(-1), p.argmax(-1)
    correct = (pred == labels).astype(np.float64)
    bins = np.minimum((conf * n_bins).astype(int), n_bins - 1)
    total = 0.0
    for b in range(n_bins):
        sel = bins == b
        if sel.any():
            total += sel.mean() * abs(correct[sel].mean() - conf[sel].mean())
    return float(total)


def fit_temperature(logits: np.ndarray, labels: np.ndarray, lo: float = 0.05, hi: float = 20.0) -> float:
    """The T in [lo, hi] minimising NLL. NLL is convex in 1/T, so unimodal in log T:
    golden-section search on log T is exact to the tolerance and deterministic."""
    logits, labels = np.asarray(logits), np.asarray(labels)
    if logits.ndim != 2 or labels.shape != (logits.shape[0],) or len(labels) == 0:
        raise CalibrationError(f"need logits [N, C] and labels [N] with N > 0, got {logits.shape}, {labels.shape}")
    a, b = np.log(lo), np.log(hi)
    f = lambda u: nll(logits, labels, float(np.exp(u)))
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    while b - a > 1e-5:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - GOLDEN * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + GOLDEN * (b - a)
            fd = f(d)
    return float(np.exp((a + b) / 2))


def calibrate_head(logits: np.ndarray, labels: np.ndarray) -> dict:
    lo, hi = 0.05, 20.0
    t = fit_temperature(logits, labels, lo, hi)
    at_bound = not lo * 1.001 < t < hi * 0.999
    if at_bound:
        log.warning("temperature %.3g is at the search bound [%g, %g]: the head is far from calibrated", t, lo, hi)
    return {
        "temperature": t,
        "at_bound": at_bound,
        "n": int(len(labels)),
        "nll_before": nll(logits, labels),
        "nll_after": nll(logits, labels, t),
        "ece_before": ece(logits, labels),
        "ece_after": ece(logits, labels, t),
    }


@torch.no_grad()
def head_logits(model, windows, batch: int = 64) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Logits and labels of the reward and value predictions over every window.

    Position i predicts token i+1 with head matrix i mod D: reward tokens are predicted at
    i mod D == D-3, value tokens at D-2. Positions past the episode end are skipped."""
    d, v = model.transition_dim, model.vocab_size
    out = {"reward": ([], []), "value": ([], [])}
    for i in range(0, len(windows), batch):
        x, y, m = windows.batch(np.arange(i, min(i + batch, len(windows))))
        logits = model(torch.as_tensor(x)).numpy()
        pos = np.arange(x.shape[1]) % d
        for head, dim in (("reward", d - 3), ("value", d - 2)):
            sel = (pos[None, :] == dim) & (m > 0) & (y < v)
            out[head][0].append(logits[sel])
            out[head][1].append(y[sel])
    return {h: (np.concatenate(z), np.concatenate(lab)) for h, (z, lab) in out.items()}


class HeldOut(NamedTuple):
    """A trained model with its held-out split of the data it was trained on."""

    model: object
    episodes: list
    """The held-out episodes, in dataset order."""
    indices: list
    """Their indices in the dataset."""
    disc: QuantileDiscretizer
    windows: object
    """At most `max_windows` evenly spaced windows of `episodes`."""


def load_heldout(model_dir: Path, dataset: Path, max_windows: int) -> HeldOut:
    """The model of `model_dir/state.pt`, its held-out episodes of `dataset` (the split tt.train
    recorded), its discretizer, and at most `max_windows` evenly spaced held-out windows."""
    blob = torch.load(str(model_dir / "state.pt"), map_location="cpu", weights_only=False)
    training = blob.get("training")
    if not training or "heldout_episodes" not in training:
        raise CalibrationError(f"{model_dir}/state.pt has no held-out split: use a model made by tt.train")
    cfg = training["config"]
    model = load_state(model_dir / "state.pt")
    # the episodes exactly as tt.train read them: the split is a list of their indices
    episodes = load_episodes(dataset, drop_incomplete=TRAINING_DROP_INCOMPLETE)
    held = [episodes[i] for i in training["heldout_episodes"]]
    disc = QuantileDiscretizer(np.asarray(blob["bin_edges"]).T)
    windows = make_windows(held, disc, cfg["discount"], cfg["penalty"], cfg["seq_len"])
    if len(windows) > max_windows:
        keep = np.linspace(0, len(windows) - 1, max_windows).round().astype(np.int64)
        windows.starts = windows.starts[keep]
    return HeldOut(model, held, [int(i) for i in training["heldout_episodes"]], disc, windows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="trained model directory (state.pt, model.json)")
    p.add_argument("--dataset", type=Path, required=True, help="the dataset the model was trained on")
    p.add_argument("--max-windows", type=int, default=4096, help="held-out windows used (evenly spaced)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    logging.getLogger("tt").setLevel(logging.INFO)
    try:
        model, _, _, _, windows = load_heldout(args.model, args.dataset, args.max_windows)
    except CalibrationError as e:
        p.error(str(e))
    report = {h: calibrate_head(*zl) for h, zl in head_logits(model, windows).items()}
    for h, r in report.items():
        log.info("%s head: T = %.3f, NLL %.4f -> %.4f, ECE %.4f -> %.4f (n = %d)", h, r["temperature"],
                 r["nll_before"], r["nll_after"], r["ece_before"], r["ece_after"], r["n"])
    (args.model / "calibration.json").write_text(json.dumps(report, indent=1) + "\n")
    meta_path = args.model / "model.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        meta["temperature"] = {h: report[h]["temperature"] for h in ("reward", "value")}
        meta.setdefault("training", {})["calibration"] = report
        meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
