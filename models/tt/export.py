"""Export a GPT to the directory format of docs/model-format.md: prefill.onnx, decode.onnx,
extend.onnx, weights.safetensors, model.json.

The graphs are checked against the PyTorch full-window forward with ONNX Runtime before
model.json is written, so a directory with a model.json has passed that check.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .model import GPT

FORMAT_VERSION = 4
GRAPHS = ("prefill", "decode", "extend")
# The weights as TT's state_dict names them (without the attention masks, which the format fixes),
# for runtimes that compute the model themselves (the Rust native path).
WEIGHTS_FILE = "weights.safetensors"
OPSET = 20
PARITY_TOL = 1e-4

log = logging.getLogger(__name__)


class ExportError(RuntimeError):
    """The exported graphs disagree with PyTorch, or the metadata is inconsistent."""


class PrefillGraph(nn.Module):
    def __init__(self, model: GPT):
        super().__init__()
        self.model = model

    def forward(self, tokens):
        return self.model.prefill(tokens)


class DecodeGraph(nn.Module):
    def __init__(self, model: GPT):
        super().__init__()
        self.model = model

    # lists, not *args: the exporter rejects *args with dynamic shapes; it flattens lists into
    # one graph input per layer
    def forward(self, token, position, cache_keys: list, cache_values: list):
        return self.model.decode(token, position, cache_keys, cache_values)


class ExtendGraph(nn.Module):
    def __init__(self, model: GPT):
        super().__init__()
        self.model = model

    def forward(self, tokens, position, cache_keys: list, cache_values: list):
        return self.model.extend(tokens, position, cache_keys, cache_values)


def cache_input_names(n_layer: int) -> list[str]:
    """Decode / extend inputs holding the cache, in graph order: every layer's keys, then its values."""
    return [f"cache_keys_{i}" for i in range(n_layer)] + [f"cache_values_{i}" for i in range(n_layer)]


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def export_weights(model: GPT, out_dir: Path) -> None:
    """Write the float32 weights to WEIGHTS_FILE, keyed by TT's state_dict names."""
    from safetensors.numpy import save_file

    tensors = {
        k: v.detach().to(torch.float32).contiguous().numpy()
        for k, v in model.state_dict().items()
        if not k.endswith(".attn.mask")
    }
    save_file(tensors, str(out_dir / WEIGHTS_FILE))


def _cache_shape(model: GPT, batch: int, capacity: int):
    """Shape of one layer's key (or value) cache, [B, H, C, hd]."""
    c = model.cfg
    return (batch, c.n_head, capacity, c.n_embd // c.n_head)


def export_graphs(model: GPT, out_dir: Path) -> None:
    """Trace the three graphs with dynamic batch (and window length / cache capacity) and save them."""
    model = model.eval()
    c = model.cfg
    out_dir.mkdir(parents=True, exist_ok=True)
    # the exporter logs one warning per optional torchvision op it cannot register
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    batch = torch.export.Dim("batch", min=1, max=1 << 16)
    seq = torch.export.Dim("seq", min=1, max=c.block_size)
    cap = torch.export.Dim("capacity", min=2, max=1 << 16)
    t0 = min(c.block_size, 2 * c.transition_dim + 1)
    tokens = torch.randint(0, c.vocab_size, (2, t0), dtype=torch.int64)
    with torch.no_grad():
        prog = torch.onnx.export(
            PrefillGraph(model),
            (tokens,),
            dynamo=True,
            opset_version=OPSET,
            input_names=["tokens"],
            output_names=["logits", "keys", "values"],
            dynamic_shapes={"tokens": {0: batch, 1: seq}},
            verbose=False,
        )
        prog.save(str(out_dir / "prefill.onnx"))
        ck = [torch.zeros(_cache_shape(model, 2, c.block_size)) for _ in range(c.n_layer)]
        per_layer = [{0: batch, 2: cap}] * c.n_layer
        prog = torch.onnx.export(
            DecodeGraph(model),
            (tokens[:, :1], torch.tensor([3], dtype=torch.int64), ck, [x.clone() for x in ck]),
            dynamo=True,
            opset_version=OPSET,
            input_names=["token", "position", *cache_input_names(c.n_layer)],
            output_names=["logits", "new_keys", "new_values"],
            dynamic_shapes={
                "token": {0: batch},
                "position": None,
                "cache_keys": per_layer,
                "cache_values": per_layer,
            },
            verbose=False,
        )
        prog.save(str(out_dir / "decode.onnx"))
        # a chunk of T != C new tokens at a position > 1, so no size is specialised on
        prog = torch.onnx.export(
            ExtendGraph(model),
            (tokens, torch.tensor([3], dtype=torch.int64), ck, [x.clone() for x in ck]),
            dynamo=True,
            opset_version=OPSET,
            input_names=["tokens", "position", *cache_input_names(c.n_layer)],
            output_names=["logits", "new_keys", "new_values"],
            dynamic_shapes={
                "tokens": {0: batch, 1: seq},
                "position": None,
                "cache_keys": per_layer,
                "cache_values": per_layer,
            },
            verbose=False,
        )
        prog.save(str(out_dir / "extend.onnx"))


def _session(path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def decode_step(session, token: np.ndarray, position: int, ck: np.ndarray, cv: np.ndarray):
    """Runs decode.onnx on stacked caches [L, B, H, C, hd] and writes the new slot into them.

    The host-side half of the decode contract: returns (logits, new_keys, new_values).
    """
    n_layer = ck.shape[0]
    feed = {"token": token, "position": np.array([position], dtype=np.int64)}
    feed.update(zip(cache_input_names(n_layer), [*ck, *cv]))
    logits, nk, nv = session.run(None, feed)
    ck[:, :, :, position : position + 1] = nk
    cv[:, :, :, position : position + 1] = nv
    return logits, nk, nv


def extend_step(session, tokens: np.ndarray, position: int, ck: np.ndarray, cv: np.ndarray):
    """Runs extend.onnx on stacked caches [L, B, H, C, hd] and writes the T new slots into them.

    The host-side half of the extend contract: returns (logits, new_keys, new_values).
    """
    n_layer, t = ck.shape[0], tokens.shape[1]
    feed = {"tokens": tokens, "position": np.array([position], dtype=np.int64)}
    feed.update(zip(cache_input_names(n_layer), [*ck, *cv]))
    logits, nk, nv = session.run(None, feed)
    ck[:, :, :, position : position + t] = nk
    cv[:, :, :, position : position + t] = nv
    return logits, nk, nv


def extend_cases(transition_dim: int, block_size: int) -> list[tuple[int, int]]:
    """(position, T) splits of a window the extend check covers, all with position >= 1.

    One token; a chunk ending on a value token; one starting on it; one spanning a value
    token and the transition boundary after it; one longer than a transition; the rest of the
    window after its first token; the last tokens of a full window.
    """
    d, n = transition_dim, block_size
    cases = [(d + 2, 1), (d + 1, d - 1), (d - 1, 2), (d - 3, 5), (d + 3, d + 4), (1, n - 1), (n - d, d)]
    return [(p, t) for p, t in cases if p >= 1 and t >= 1 and p + t <= n]


def verify_graphs(model: GPT, out_dir: Path, seed: int = 0, tol: float = PARITY_TOL) -> float:
    """Compare ORT prefill, token-by-token decode and chunked extend with the PyTorch forward.

    Extend runs after an ORT prefill of the first `position` tokens, with junk in the cache
    slots it must ignore, at each split of `extend_cases`; its logits and new keys / values are
    compared with the full-window forward and prefill, and at T = 1 with decode.onnx too.
    Returns the largest absolute difference over all graphs; raises ExportError above `tol`.
    """
    model = model.eval()
    c = model.cfg
    g = torch.Generator().manual_seed(seed)
    b, t = 3, c.block_size
    tokens = torch.randint(0, c.vocab_size + 1, (b, t), generator=g, dtype=torch.int64)
    with torch.no_grad():
        ref = model(tokens).numpy()
    prefill = _session(out_dir / "prefill.onnx")
    logits, keys, values = prefill.run(None, {"tokens": tokens.numpy()})
    worst = float(np.abs(logits - ref).max())
    short = prefill.run(None, {"tokens": tokens[:, :5].numpy()})[0]
    worst = max(worst, float(np.abs(short - ref[:, :5]).max()))

    decode = _session(out_dir / "decode.onnx")
    cap = t + 3  # capacity above the window, with junk in the unused slots
    shape = (c.n_layer, *_cache_shape(model, b, cap))
    ck = np.random.default_rng(seed).standard_normal(shape).astype(np.float32)
    cv = ck[::-1].copy()
    for p in range(t):
        out, nk, nv = decode_step(decode, tokens[:, p : p + 1].numpy(), p, ck, cv)
        worst = max(worst, float(np.abs(out - ref[:, p]).max()))
    worst = max(worst, float(np.abs(ck[:, :, :, :t] - keys).max()))
    worst = max(worst, float(np.abs(cv[:, :, :, :t] - values).max()))

    extend = _session(out_dir / "extend.onnx")
    rng = np.random.default_rng(seed + 1)
    for i, (p, n) in enumerate(extend_cases(c.transition_dim, t)):
        cap = p + n + 3 * (i % 2)  # exactly position + T, or junk slots above it
        _, pk, pv = prefill.run(None, {"tokens": tokens[:, :p].numpy()})
        shape = (c.n_layer, *_cache_shape(model, b, cap))
        ck = rng.standard_normal(shape).astype(np.float32) * 100
        cv = rng.standard_normal(shape).astype(np.float32) * 100
        ck[:, :, :, :p], cv[:, :, :, :p] = pk, pv
        if n == 1:
            one = decode_step(decode, tokens[:, p : p + 1].numpy(), p, ck.copy(), cv.copy())
        out, nk, nv = extend_step(extend, tokens[:, p : p + n].numpy(), p, ck, cv)
        worst = max(worst, float(np.abs(out - ref[:, p : p + n]).max()))
        worst = max(worst, float(np.abs(nk - keys[:, :, :, p : p + n]).max()))
        worst = max(worst, float(np.abs(nv - values[:, :, :, p : p + n]).max()))
        if n == 1:
            worst = max(worst, float(np.abs(out[:, 0] - one[0]).max()))
            worst = max(worst, float(np.abs(nk - one[1]).max()), float(np.abs(nv - one[2]).max()))
    if not worst <= tol:
        raise ExportError(f"ONNX logits differ from PyTorch by {worst:.3g} (> {tol})")
    log.info("ONNX parity: max |diff| = %.3g", worst)
    return worst


def write_model_json(
    model: GPT,
    out_dir: Path,
    bin_edges: np.ndarray,
    *,
    name: str,
    env: str | None = None,
    discount: float = 0.99,
    temperature: dict | None = None,
    dataset: dict | None = None,
    training: dict | None = None,
) -> dict:
    """Write model.json (with the sha256 of each graph and of the weights) and return it."""
    c = model.cfg
    edges = np.asarray(bin_edges, dtype=np.float64)
    if edges.shape != (c.transition_dim, c.vocab_size + 1):
        raise ExportError(
            f"bin_edges must be [D={c.transition_dim}, V+1={c.vocab_size + 1}], got {list(edges.shape)}"
        )
    if not np.all(np.isfinite(edges)) or np.any(np.diff(edges, axis=1) < 0):
        raise ExportError("bin_edges must be finite and non-decreasing per dimension")
    temperature = temperature or {"reward": 1.0, "value": 1.0}
    for head in ("reward", "value"):
        if not temperature.get(head, 0) > 0:
            raise ExportError(f"temperature.{head} must be > 0, got {temperature.get(head)}")
    meta = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "env": env,
        "observation_dim": c.observation_dim,
        "action_dim": c.action_dim,
        "vocab_size": c.vocab_size,
        "transition_dim": c.transition_dim,
        "block_size": c.block_size,
        "n_layer": c.n_layer,
        "n_head": c.n_head,
        "n_embd": c.n_embd,
        "discount": float(discount),
        "bin_edges": edges.tolist(),
        "temperature": {"reward": float(temperature["reward"]), "value": float(temperature["value"])},
        "dataset": dataset or {"name": None, "sha256": None, "transitions": 0},
        "training": training or {},
        "graphs": {
            g: {"file": f"{g}.onnx", "sha256": sha256_file(out_dir / f"{g}.onnx")}
            for g in GRAPHS
        },
        "weights": {"file": WEIGHTS_FILE, "sha256": sha256_file(out_dir / WEIGHTS_FILE)},
    }
    (out_dir / "model.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def export_model(model: GPT, out_dir: Path | str, bin_edges: np.ndarray, **meta) -> dict:
    """Export, verify against PyTorch, then write model.json; returns the metadata."""
    out_dir = Path(out_dir)
    stale = out_dir / "model.json"
    if stale.exists():
        stale.unlink()  # a model.json must only ever sit next to graphs that passed the check
    export_graphs(model, out_dir)
    export_weights(model, out_dir)
    worst = verify_graphs(model, out_dir)
    training = dict(meta.pop("training", None) or {})
    training["onnx_max_abs_diff"] = worst
    return write_model_json(model, out_dir, bin_edges, training=training, **meta)


def save_state(model: GPT, path: Path | str, **extra) -> None:
    """state_dict + config, for loading the reference PyTorch model later."""
    torch.save({"state_dict": model.state_dict(), "config": model.cfg.to_dict(), **extra}, str(path))


def load_state(path: Path | str) -> GPT:
    from .model import GPTConfig

    blob = torch.load(str(path), map_location="cpu", weights_only=False)
    model = GPT(GPTConfig(**blob["config"]))
    model.load_state_dict(blob["state_dict"], strict=True)
    return model.eval()


def reexport(model_dir: Path | str) -> dict:
    """Re-exports `model_dir`'s graphs from its state.pt in the current format.

    Keeps every field of the existing model.json (bin edges, temperatures, dataset, training,
    and anything a later pass added); only the format version, the graphs' hashes and the parity
    figure change, and `previous_export` records the format version and graphs (with their
    sha256s) it replaces. The weights are only read: state.pt must be byte-equal afterwards.
    The new graphs are built and checked in a scratch directory first, so a failed re-export
    leaves the old model untouched.
    """
    import shutil
    import tempfile

    model_dir = Path(model_dir)
    meta_path = model_dir / "model.json"
    if not meta_path.exists():
        raise ExportError(f"{meta_path} does not exist: nothing to re-export")
    old = json.loads(meta_path.read_text())
    state = model_dir / "state.pt"
    state_sha = sha256_file(state)
    model = load_state(state)
    c = model.cfg
    for key, have in [
        ("vocab_size", c.vocab_size),
        ("observation_dim", c.observation_dim),
        ("action_dim", c.action_dim),
        ("block_size", c.block_size),
        ("n_layer", c.n_layer),
        ("n_head", c.n_head),
        ("n_embd", c.n_embd),
    ]:
        if old.get(key) != have:
            raise ExportError(f"{model_dir}: model.json {key} = {old.get(key)} but state.pt has {have}")
    with tempfile.TemporaryDirectory(dir=model_dir.parent, prefix=f".{model_dir.name}-export-") as tmp:
        tmp = Path(tmp)
        meta = export_model(
            model,
            tmp,
            np.asarray(old["bin_edges"]),
            name=old["name"],
            env=old.get("env"),
            discount=old.get("discount", 0.99),
            temperature=old.get("temperature"),
            dataset=old.get("dataset"),
            training=old.get("training"),
        )
        meta = {
            **old,
            **meta,
            "previous_export": {
                "format_version": old.get("format_version"),
                "graphs": old.get("graphs"),
                **({"weights": old["weights"]} if "weights" in old else {}),
            },
        }
        if sha256_file(state) != state_sha:
            raise ExportError(f"{state} changed during the re-export: the weights must stay untouched")
        for f in [*(f"{g}.onnx" for g in GRAPHS), WEIGHTS_FILE]:
            shutil.copyfile(tmp / f, model_dir / f)
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def add_weights(model_dir: Path | str) -> dict:
    """Brings a format 3 model to format 4 without touching its graphs: writes WEIGHTS_FILE from
    state.pt, after checking the existing graphs against the PyTorch forward of that state.pt
    (so the weights are those the graphs compute), and records the change as a re-export does
    (`previous_export`). The graphs and state.pt stay byte-equal."""
    model_dir = Path(model_dir)
    meta_path = model_dir / "model.json"
    old = json.loads(meta_path.read_text())
    if old.get("format_version") != 3:
        raise ExportError(
            f"{meta_path}: format_version {old.get('format_version')}; --add-weights takes a format 3 "
            "model (re-export other formats without it)"
        )
    before = {g: sha256_file(model_dir / f"{g}.onnx") for g in GRAPHS}
    model = load_state(model_dir / "state.pt")
    worst = verify_graphs(model, model_dir)
    export_weights(model, model_dir)
    after = {g: sha256_file(model_dir / f"{g}.onnx") for g in GRAPHS}
    if after != before or any(old["graphs"][g]["sha256"] != before[g] for g in GRAPHS):
        raise ExportError(f"{model_dir}: the graphs differ from model.json's sha256s")
    meta = {
        **old,
        "format_version": FORMAT_VERSION,
        "weights": {"file": WEIGHTS_FILE, "sha256": sha256_file(model_dir / WEIGHTS_FILE)},
        "previous_export": {"format_version": 3, "graphs": old["graphs"], "weights_check_max_abs_diff": worst},
    }
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def main(argv=None) -> int:
    """`python -m tt.export --model DIR`: re-export DIR from DIR/state.pt in the current format
    (`--add-weights`: only add the weights file to a format 3 model, keeping its graphs)."""
    import argparse

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--model", type=Path, required=True, help="exported model directory with state.pt")
    p.add_argument("--add-weights", action="store_true", help="format 3 -> 4, graphs kept byte for byte")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.add_weights:
        meta = add_weights(args.model)
        print(
            f"{args.model}: format_version {meta['format_version']}, graphs kept; their parity with "
            f"state.pt max |diff| {meta['previous_export']['weights_check_max_abs_diff']:.3g}"
        )
        return 0
    meta = reexport(args.model)
    print(
        f"{args.model}: format_version {meta['format_version']}, "
        f"ONNX parity max |diff| {meta['training']['onnx_max_abs_diff']:.3g}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
