"""Train a Trajectory Transformer on an offline dataset, then export it.

    PYTHONPATH=models python -m tt.train --dataset PATH --out DIR [--config cpu|cpu-long|paper] [--seed 0]

PATH: a Minari dataset directory (or its main_data.hdf5) or a D4RL flat HDF5 file.
Optimisation is TT's: weighted token cross-entropy (obs 1, act 5, reward 1, value 1), AdamW
(betas 0.9/0.95, weight decay 0.1 on Linear and head weights only), lr 6e-4, grad-norm clip 1,
linear warm-up then cosine decay to 10% (held there), batch 256, epochs int(1e6 / windows * 50).
The run checkpoints DIR/checkpoint.pt after every epoch (model, optimiser, RNG states, data
order, step) and resumes from it when started again with the same arguments.
At the end DIR gets state.pt, training.json and the export (model.json, prefill.onnx, decode.onnx).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .dataset import (
    TRAINING_DROP_INCOMPLETE,
    dataset_sha256,
    fit_discretizer,
    load_episodes,
    make_windows,
    split_episodes,
)
from .discretizer import QuantileDiscretizer
from .model import GPT, EinLinear, GPTConfig

log = logging.getLogger("tt.train")


@dataclass
class TrainConfig:
    """Everything that decides the trained weights (recorded in model.json)."""

    vocab_size: int = 100
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 128
    seq_len: int = 10  # transitions per training window; block_size = seq_len * D - 1
    dropout: float = 0.1
    attn_dropout: float | None = None  # None: `dropout` (TT uses one rate for all three)
    action_weight: float = 5.0
    reward_weight: float = 1.0
    value_weight: float = 1.0
    discount: float = 0.99
    penalty: float = -100.0
    batch_size: int = 256
    lr: float = 6e-4
    betas: tuple = (0.9, 0.95)
    weight_decay: float = 0.1
    grad_clip: float = 1.0
    epochs: int | None = None  # None: TT's rule int(1e6 / n_windows * 50)
    steps_per_epoch: int | None = None  # None: one pass over the training windows
    warmup_epochs: float = 1.0  # TT: warm-up over one epoch of tokens
    decay_epochs: float | None = 20.0  # TT: cosine over 20 epochs of tokens; None: the whole run
    heldout_fraction: float = 0.05
    heldout_windows: int | None = None  # None: every held-out window
    check_value_bins: bool = True  # refuse zero-width value bins (TT's sparse-reward error)
    seed: int = 0


PRESETS = {
    # TT's sizes and schedule, meant for a GPU.
    "paper": TrainConfig(),
    # Small enough for 2 CPU cores: 2 layers of 64, batch 64, 6 "epochs" of 250 steps (1500 steps,
    # each epoch a random 16k-window slice of a shuffled order). `python -m tt.bench` measured
    # 2.8 s per step at D = 25 with the 2 cores shared by other jobs (load ~6): ~70 min a run;
    # the cosine decay spans the whole run.
    "cpu": TrainConfig(
        n_layer=2, n_head=2, n_embd=64, batch_size=64, epochs=6, steps_per_epoch=250,
        decay_epochs=None, heldout_windows=1024,
    ),
    # The cpu sizes trained four times as long (24 epochs of 250 steps: 6000 steps, about 2
    # passes over a 200k-transition dataset) without attention dropout, which lets training use
    # the fused attention kernel: `python -m tt.bench --presets cpu cpu-long --steps 5
    # --torch-threads 1` measured 0.43 s per step at D = 25 and 0.26 s at D = 16 on one idle core
    # (`cpu`: 0.64 s and 0.38 s); the shipped runs took 2593 s (D = 25) and 1286 s (D = 16) with
    # one thread, two runs side by side. Embedding and residual dropout stay at TT's 0.1.
    "cpu-long": TrainConfig(
        n_layer=2, n_head=2, n_embd=64, batch_size=64, epochs=24, steps_per_epoch=250,
        decay_epochs=None, heldout_windows=1024, attn_dropout=0.0,
    ),
}


class TrainError(RuntimeError):
    """The run cannot proceed (e.g. a checkpoint made with other settings)."""


def schedule(step: int, cfg: TrainConfig, steps_per_epoch: int, epochs: int) -> float:
    """lr multiplier: linear warm-up, cosine to 0.1, then held at 0.1."""
    warm = max(1, round(cfg.warmup_epochs * steps_per_epoch))
    total = round((cfg.decay_epochs if cfg.decay_epochs is not None else epochs) * steps_per_epoch)
    if step < warm:
        return (step + 1) / warm
    progress = min(1.0, (step - warm) / max(1, total - warm))
    return max(0.1, 0.5 * (1.0 + math.cos(math.pi * progress)))


def make_optimizer(model: GPT, cfg: TrainConfig) -> torch.optim.AdamW:
    """TT's parameter groups: decay Linear and per-dimension head weights only."""
    decay, no_decay = [], []
    for mod in model.modules():
        for name, p in mod.named_parameters(recurse=False):
            if name == "weight" and isinstance(mod, (torch.nn.Linear, EinLinear)):
                decay.append(p)
            else:
                no_decay.append(p)  # biases, LayerNorm, token embedding, pos_emb
    groups = [
        {"params": decay, "weight_decay": cfg.weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=tuple(cfg.betas))


def model_config(cfg: TrainConfig, obs_dim: int, act_dim: int) -> GPTConfig:
    d = obs_dim + act_dim + 2
    return GPTConfig(
        vocab_size=cfg.vocab_size, observation_dim=obs_dim, action_dim=act_dim, block_size=cfg.seq_len * d - 1,
        n_layer=cfg.n_layer, n_head=cfg.n_head, n_embd=cfg.n_embd, embd_pdrop=cfg.dropout,
        resid_pdrop=cfg.dropout, attn_pdrop=cfg.dropout if cfg.attn_dropout is None else cfg.attn_dropout,
        action_weight=cfg.action_weight, reward_weight=cfg.reward_weight, value_weight=cfg.value_weight,
    )


@torch.no_grad()
def heldout_loss(model: GPT, windows, which: np.ndarray, batch: int, device) -> float:
    """The training objective on held-out windows (dropout off), averaged over windows."""
    was_training = model.training
    model.eval()
    total = 0.0
    for i in range(0, len(which), batch):
        x, y, m = (torch.as_tensor(a, device=device) for a in windows.batch(which[i : i + batch]))
        total += model.loss(x, y, m).item() * len(x)
    model.train(was_training)
    return total / max(1, len(which))


def _rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


class Trainer:
    """One run: data, model, optimiser and the loop, with checkpoint/resume of all of its state."""

    def __init__(self, dataset: Path, out: Path, cfg: TrainConfig, device: str = "cpu"):
        self.dataset, self.out, self.cfg, self.device = Path(dataset), Path(out), cfg, torch.device(device)
        episodes = load_episodes(self.dataset, drop_incomplete=TRAINING_DROP_INCOMPLETE)
        ckpt_path = self.out / "checkpoint.pt"
        self.ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False) if ckpt_path.exists() else None
        # fields added after a checkpoint was written take their defaults (the old behaviour)
        saved = {**asdict(TrainConfig()), **self.ckpt["train_config"]} if self.ckpt is not None else None
        if saved is not None and saved != asdict(cfg):
            raise TrainError(f"{ckpt_path} was made with other settings; use a fresh --out or the same settings")
        # A checkpoint resumes only on the data it was made on: a dataset rebuilt on another CPU
        # can hold other episodes (docs/datasets.md), and its windows would silently differ.
        self.dataset_sha256 = dataset_sha256(self.dataset)
        made_on = self.ckpt.get("dataset_sha256") if self.ckpt is not None else None
        if made_on is not None and made_on != self.dataset_sha256:
            raise TrainError(f"{ckpt_path} was made on a dataset with sha256 {made_on}, but {self.dataset} has "
                             f"{self.dataset_sha256}; rebuild the dataset it was made on or use a fresh --out")
        if self.ckpt is not None and made_on is None:
            log.warning("%s does not record its dataset's sha256; resuming on %s unchecked", ckpt_path, self.dataset)
        if self.ckpt is not None:
            self.disc = QuantileDiscretizer(np.asarray(self.ckpt["bin_edges"]).T)
            train_idx, held_idx = (np.asarray(self.ckpt[k]) for k in ("train_episodes", "heldout_episodes"))
        else:
            self.disc = fit_discretizer(episodes, cfg.vocab_size, cfg.discount, cfg.penalty,
                                        check_value_bins=cfg.check_value_bins)
            train_idx, held_idx = split_episodes(len(episodes), cfg.heldout_fraction, cfg.seed)
        self.train_idx, self.held_idx = train_idx, held_idx
        self.n_transitions = sum(len(ep["rewards"]) for ep in episodes)
        mk = lambda idx: make_windows([episodes[i] for i in idx], self.disc, cfg.discount, cfg.penalty, cfg.seq_len)
        self.train_w, self.held_w = mk(train_idx), mk(held_idx)
        if len(self.train_w) < cfg.batch_size:
            raise TrainError(f"{len(self.train_w)} training windows, fewer than a batch of {cfg.batch_size}")
        obs_dim, act_dim = episodes[0]["observations"].shape[1], episodes[0]["actions"].shape[1]
        self.spe = cfg.steps_per_epoch or len(self.train_w) // cfg.batch_size
        self.epochs = cfg.epochs or max(1, int(1e6 / len(self.train_w) * 50))
        self.total_steps = self.spe * self.epochs

        torch.manual_seed(cfg.seed)
        self.model = GPT(model_config(cfg, obs_dim, act_dim)).to(self.device)
        self.opt = make_optimizer(self.model, cfg)
        self.rng = np.random.default_rng(cfg.seed)
        held_rng = np.random.default_rng(cfg.seed + 1)
        held = held_rng.permutation(len(self.held_w))
        self.held_which = np.sort(held[: cfg.heldout_windows] if cfg.heldout_windows else held)
        self.step, self.perm, self.cursor, self.history = 0, np.zeros(0, np.int64), 0, []
        self.recent: list[float] = []  # training losses of the epoch in progress
        if self.ckpt is not None:
            self._restore(self.ckpt)

    # -- checkpoint --------------------------------------------------------------------------
    def _state(self) -> dict:
        return {
            "train_config": asdict(self.cfg),
            "model_config": self.model.cfg.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "perm": self.perm,
            "cursor": self.cursor,
            "numpy_rng": _rng_state(self.rng),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None,
            "history": self.history,
            "recent": self.recent,
            "bin_edges": self.disc.edges.T.tolist(),
            "train_episodes": self.train_idx.tolist(),
            "heldout_episodes": self.held_idx.tolist(),
            "dataset_sha256": self.dataset_sha256,
        }

    def save_checkpoint(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / "checkpoint.pt.tmp"
        torch.save(self._state(), tmp)
        os.replace(tmp, self.out / "checkpoint.pt")

    def _restore(self, ck: dict) -> None:
        self.model.load_state_dict(ck["model"], strict=True)
        self.opt.load_state_dict(ck["optimizer"])
        self.step, self.perm, self.cursor, self.history = ck["step"], ck["perm"], ck["cursor"], ck["history"]
        self.recent = ck["recent"]
        self.rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
        if ck["cuda_rng"] is not None and self.device.type == "cuda":
            torch.cuda.set_rng_state_all(ck["cuda_rng"])
        log.info("resumed from step %d", self.step)

    # -- loop --------------------------------------------------------------------------------
    def _next_batch(self) -> np.ndarray:
        b = self.cfg.batch_size
        if self.cursor + b > len(self.perm):
            self.perm, self.cursor = self.rng.permutation(len(self.train_w)), 0
        which = self.perm[self.cursor : self.cursor + b]
        self.cursor += b
        return which

    def train_step(self) -> float:
        self.model.train()
        x, y, m = (torch.as_tensor(a, device=self.device) for a in self.train_w.batch(self._next_batch()))
        for g in self.opt.param_groups:
            g["lr"] = self.cfg.lr * schedule(self.step, self.cfg, self.spe, self.epochs)
        loss = self.model.loss(x, y, m)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.step += 1
        return loss.item()

    def run(self, stop_after: int | None = None) -> None:
        """Train to the end (or to step `stop_after`), checkpointing at every epoch end and at the stop."""
        end = self.total_steps if stop_after is None else min(stop_after, self.total_steps)
        t0 = time.time()
        while self.step < end:
            self.recent.append(self.train_step())
            if self.step % self.spe == 0:
                held = heldout_loss(self.model, self.held_w, self.held_which, self.cfg.batch_size, self.device)
                self.history.append(
                    {"epoch": self.step // self.spe, "step": self.step, "train_loss": float(np.mean(self.recent)),
                     "heldout_loss": held, "seconds": time.time() - t0}
                )
                log.info("epoch %d/%d step %d train %.4f held-out %.4f (%.0f s)", self.step // self.spe,
                         self.epochs, self.step, np.mean(self.recent), held, time.time() - t0)
                self.recent = []
                self.save_checkpoint()
        if self.step % self.spe != 0:
            self.save_checkpoint()

    @property
    def finished(self) -> bool:
        return self.step >= self.total_steps

    def summary(self) -> dict:
        return {
            "config": asdict(self.cfg),
            "steps": self.step,
            "epochs": self.epochs,
            "steps_per_epoch": self.spe,
            "train_windows": len(self.train_w),
            "heldout_windows": int(len(self.held_which)),
            "heldout_loss": self.history[-1]["heldout_loss"] if self.history else None,
            "history": self.history,
            "train_episodes": self.train_idx.tolist(),
            "heldout_episodes": self.held_idx.tolist(),
        }

    def finish(self, name: str, env: str | None, export: bool = True) -> dict:
        """state.pt, training.json and (optionally) the ONNX export with model.json."""
        from .export import export_model, save_state

        model = self.model.to("cpu").eval()
        summary = self.summary()
        dataset = {"name": self.dataset.name, "path": str(self.dataset), "sha256": dataset_sha256(self.dataset),
                   "transitions": self.n_transitions}
        save_state(model, self.out / "state.pt", bin_edges=self.disc.edges.T, training=summary, dataset=dataset,
                   env=env, name=name)
        (self.out / "training.json").write_text(json.dumps(summary, indent=1) + "\n")
        if not export:
            return summary
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return export_model(model, self.out, self.disc.edges.T, name=name, env=env, discount=self.cfg.discount,
                                dataset=dataset, training=summary)


def env_id_of(dataset: Path) -> str | None:
    """The env id recorded in a Minari dataset's metadata.json, if there is one."""
    for meta in (dataset / "data" / "metadata.json", dataset / "metadata.json", dataset.parent / "metadata.json"):
        if meta.is_file():
            spec = json.loads(meta.read_text()).get("env_spec")
            if isinstance(spec, str):
                spec = json.loads(spec)
            if isinstance(spec, dict) and spec.get("id"):
                return spec["id"]
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--config", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, help="override the preset's number of epochs")
    p.add_argument("--steps-per-epoch", type=int, help="override the preset's steps per epoch")
    p.add_argument("--batch-size", type=int, help="override the preset's batch size")
    p.add_argument("--stop-after", type=int, help="checkpoint and exit at this step (resume later)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, help="torch intra-op threads")
    p.add_argument("--name", help="model name for model.json (default: dataset folder + preset)")
    p.add_argument("--env", help="env id for model.json (default: from the Minari metadata)")
    p.add_argument("--no-export", action="store_true")
    p.add_argument("--allow-zero-width-value-bins", action="store_true",
                   help="train although the value column has zero-width bins (small or sparse-reward data)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    logging.getLogger("tt").setLevel(logging.INFO)
    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("steps_per_epoch", args.steps_per_epoch),
                                   ("batch_size", args.batch_size)) if v is not None}
    for k, v in overrides.items():
        if v < 1:
            p.error(f"--{k.replace('_', '-')} must be >= 1, got {v}")
    if args.allow_zero_width_value_bins:
        overrides["check_value_bins"] = False
    cfg = replace(PRESETS[args.config], seed=args.seed, **overrides)
    trainer = Trainer(args.dataset, args.out, cfg, args.device)
    trainer.run(args.stop_after)
    if trainer.finished:
        stem = f"{args.dataset.parent.name}-{args.dataset.name}" if args.dataset.is_dir() else args.dataset.stem
        name = args.name or f"{stem}-{args.config}"
        trainer.finish(name, args.env or env_id_of(args.dataset), export=not args.no_export)
        log.info("done: %s", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
