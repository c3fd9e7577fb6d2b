"""Convert a checkpoint directory of TT's original code into the exported format.

    PYTHONPATH=models python -m tt.convert --checkpoint logs/<dataset>/gpt/pretrained --out DIR \
        (--dataset D4RL.hdf5 | --edges EDGES.json) [--epoch N] [--env HalfCheetah-v4]

TT's directory holds args.json, model_config.pkl, data_config.pkl, trainer_config.pkl (pickled
`trajectory.utils.config.Config` objects: a class reference plus keyword arguments) and
state_<epoch>.pt (a state_dict); the largest epoch is the latest. The pickles are read without
TT's package: every class the pickle names outside a small allow-list becomes a stand-in that
records its module, name and state.

TT never saves its discretizer (it refits it from the D4RL data when planning), so the quantile
edges come either from the dataset (TT's rule, refitted here exactly as TT's loader sees the
data) or from a JSON file with D lists of V+1 edges (model.json's `bin_edges` layout).
"""

from __future__ import annotations

import argparse
import json
import pickle
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from .dataset import dataset_sha256, fit_discretizer, load_episodes
from .export import export_model, save_state
from .model import GPT, GPTConfig

# Globals a config pickle may legitimately need, resolved normally; everything else is a stand-in.
_ALLOWED = {
    ("builtins", "tuple"), ("builtins", "list"), ("builtins", "dict"), ("builtins", "set"),
    ("builtins", "frozenset"), ("builtins", "object"), ("builtins", "slice"), ("builtins", "complex"),
    ("copyreg", "_reconstructor"), ("collections", "OrderedDict"),
}


class ConvertError(ValueError):
    """The checkpoint directory is incomplete or inconsistent, or the edges do not fit the model."""


class StandIn:
    """An instance of a class from a package that is not installed: keeps the pickled state."""

    _module = "?"
    _name = "?"

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj._args = args
        obj._state = None
        return obj

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        self._state = state

    def __repr__(self):
        return f"<stand-in {self._module}.{self._name}>"

    @classmethod
    def qualname(cls) -> str:
        return f"{cls._module}.{cls._name}"


class StandInUnpickler(pickle.Unpickler):
    """Unpickles TT's config objects without importing `trajectory` (or anything else)."""

    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        return type(name, (StandIn,), {"_module": module, "_name": name})


def load_config_pickle(path: Path) -> dict:
    """The keyword arguments of a pickled `Config`, plus `_class` (the configured class's path)."""
    if not path.is_file():
        raise ConvertError(f"{path} is missing")
    with open(path, "rb") as f:
        obj = StandInUnpickler(f).load()
    state = getattr(obj, "_state", None)
    if isinstance(state, tuple) and len(state) == 2 and isinstance(state[1], dict):
        state = {**(state[0] or {}), **state[1]}  # (dict, slots) form
    if not isinstance(state, dict) or not isinstance(state.get("_dict"), dict):
        raise ConvertError(f"{path} is not a pickled TT Config (found {obj!r})")
    kwargs = dict(state["_dict"])
    cls = state.get("_class")
    kwargs["_class"] = cls.qualname() if isinstance(cls, type) and issubclass(cls, StandIn) else repr(cls)
    return kwargs


def pretrained_dir(path: Path) -> Path:
    """Accept logs/<dataset>/gpt/pretrained itself or a directory above it."""
    for cand in (path, path / "pretrained", path / "gpt" / "pretrained"):
        if (cand / "model_config.pkl").is_file():
            return cand
    raise ConvertError(f"{path}: no model_config.pkl (expected TT's logs/<dataset>/gpt/pretrained/)")


def latest_state(directory: Path, epoch: int | None = None) -> tuple[int, Path]:
    states = {}
    for f in directory.glob("state_*.pt"):
        m = re.fullmatch(r"state_(\d+)\.pt", f.name)
        if m:
            states[int(m.group(1))] = f
    if not states:
        raise ConvertError(f"{directory}: no state_<epoch>.pt")
    if epoch is None:
        epoch = max(states)
    if epoch not in states:
        raise ConvertError(f"{directory}: no state_{epoch}.pt (have epochs {sorted(states)})")
    return epoch, states[epoch]


_MODEL_KEYS = ("vocab_size", "observation_dim", "action_dim", "block_size", "n_layer", "n_head", "n_embd")
_OPTIONAL_KEYS = ("embd_pdrop", "resid_pdrop", "attn_pdrop", "action_weight", "reward_weight", "value_weight")


def gpt_config(model_cfg: dict) -> GPTConfig:
    missing = [k for k in _MODEL_KEYS if k not in model_cfg]
    if missing:
        raise ConvertError(f"model_config.pkl lacks {missing}")
    cfg = GPTConfig(**{k: int(model_cfg[k]) for k in _MODEL_KEYS},
                    **{k: float(model_cfg[k]) for k in _OPTIONAL_KEYS if k in model_cfg})
    if "transition_dim" in model_cfg and int(model_cfg["transition_dim"]) != cfg.transition_dim:
        raise ConvertError(
            f"model_config transition_dim {model_cfg['transition_dim']} != K + M + 2 = {cfg.transition_dim}"
        )
    return cfg


def tt_episodes(dataset: Path) -> list:
    """Episodes as TT's D4RL loader sees them: it iterates rows 0..N-2, so a flat file's last row
    is dropped (split at terminals and timeouts, as in our loader). TT keeps the incomplete last
    episode (rows after the last flag), so it is kept here too."""
    episodes = load_episodes(dataset, drop_incomplete=False)
    if dataset.is_file() and episodes:
        last = episodes[-1]
        episodes[-1] = {k: v[:-1] for k, v in last.items()}
        if len(episodes[-1]["rewards"]) == 0:
            episodes.pop()
    return episodes


def load_edges(path: Path, cfg: GPTConfig) -> np.ndarray:
    raw = json.loads(path.read_text())
    if not isinstance(raw, list):
        raise ConvertError(f"{path}: expected a JSON list of D lists of V+1 edges")
    try:
        edges = np.asarray(raw, dtype=np.float64)
    except ValueError as e:
        raise ConvertError(f"{path}: edges are not a rectangular list of numbers ({e})") from e
    if edges.shape != (cfg.transition_dim, cfg.vocab_size + 1):
        raise ConvertError(f"{path}: edges shape {list(edges.shape)}, model needs [{cfg.transition_dim}, {cfg.vocab_size + 1}]")
    return edges


ENV_IDS = {"halfcheetah": "HalfCheetah-v4", "hopper": "Hopper-v4", "walker2d": "Walker2d-v4", "ant": "Ant-v4"}


def convert(checkpoint: Path, out: Path, dataset: Path | None = None, edges_file: Path | None = None,
            epoch: int | None = None, env: str | None = None) -> dict:
    """Load TT's checkpoint, attach the discretizer edges, export; returns model.json."""
    if (dataset is None) == (edges_file is None):
        raise ConvertError("give exactly one of a dataset (to refit TT's discretizer) or an edges file")
    src = pretrained_dir(Path(checkpoint))
    model_cfg = load_config_pickle(src / "model_config.pkl")
    data_cfg = load_config_pickle(src / "data_config.pkl")
    trainer_cfg = load_config_pickle(src / "trainer_config.pkl")
    args = json.loads((src / "args.json").read_text()) if (src / "args.json").is_file() else {}
    cfg = gpt_config(model_cfg)
    epoch, state_path = latest_state(src, epoch)
    state = torch.load(str(state_path), map_location="cpu", weights_only=True)
    model = GPT(cfg)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise ConvertError(f"{state_path} does not match model_config.pkl: {e}") from e
    model.eval()

    discount = float(data_cfg.get("discount", 0.99))
    ds = {"name": str(data_cfg.get("env", "")), "sha256": None, "transitions": 0}
    if dataset is not None:
        if int(data_cfg.get("N", cfg.vocab_size)) != cfg.vocab_size:
            raise ConvertError(f"data_config N = {data_cfg['N']} but the model has V = {cfg.vocab_size}")
        penalty = data_cfg.get("penalty", -100.0)
        episodes = tt_episodes(Path(dataset))
        ds.update(sha256=dataset_sha256(dataset), transitions=int(sum(len(e["rewards"]) for e in episodes)))
        disc = fit_discretizer(episodes, cfg.vocab_size, discount,
                               None if penalty is None else float(penalty), check_value_bins=False)
        edges = disc.edges.T
        if edges.shape[0] != cfg.transition_dim:
            raise ConvertError(f"dataset rows have {edges.shape[0]} dims, the model {cfg.transition_dim}")
    else:
        edges = load_edges(Path(edges_file), cfg)

    name = str(data_cfg.get("env", src.parent.parent.name))
    env = env or ENV_IDS.get(name.split("-")[0])
    ds["name"] = name
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plain = lambda d: json.loads(json.dumps(d, default=repr))
    training = {"source": "trajectory-transformer checkpoint", "epoch": epoch, "model_config": plain(model_cfg),
                "data_config": plain(data_cfg), "trainer_config": plain(trainer_cfg), "args": plain(args)}
    save_state(model, out / "state.pt", bin_edges=edges, training=training)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return export_model(model, out, edges, name=f"tt-{name}", env=env, discount=discount, dataset=ds,
                            training=training)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=Path, help="the D4RL/Minari data the model was trained on")
    src.add_argument("--edges", type=Path, help="JSON: D lists of V+1 quantile edges")
    p.add_argument("--epoch", type=int, help="default: the largest state_<epoch>.pt")
    p.add_argument("--env", help="env id for model.json (default: from the dataset name, Gymnasium v4)")
    args = p.parse_args(argv)
    try:
        convert(args.checkpoint, args.out, args.dataset, args.edges, args.epoch, args.env)
    except ConvertError as e:
        print(f"convert: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
