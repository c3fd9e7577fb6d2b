"""Resumable online SAC (sbx, JAX) that leaves behind what D4RL-style datasets need.

Every `--ckpt-every` env steps it writes
  * an actor snapshot `snapshots/actor_<step>.npz` (actor parameters only, small), evaluated with
    the numpy actor that the dataset builder uses, its returns recorded in `manifest.json`;
  * a checkpoint `ckpt/` (all network and optimiser states, JAX keys, counters, numpy RNG states
    and the replay buffer contents) so that a killed run resumes from the last checkpoint.
The replay buffer is sized to the whole budget and never overwritten, so `medium-replay` is the
buffer prefix up to the medium snapshot's step.

Run from `models/`:  python -m data.train_sac --env HalfCheetah-v5 --steps 300000 \
    --out ../data/sac/HalfCheetah-v5 --seed 0
"""

from __future__ import annotations

import os

# One thread: the machine is shared, and single-threaded XLA was measured fastest here.
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import pickle  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
from flax import serialization  # noqa: E402

from data.actor import NumpyActor  # noqa: E402
from data.envs import family, normalized_score  # noqa: E402

log = logging.getLogger("train_sac")

REPLAY_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


class TrainConfigError(ValueError):
    """Raised when a resumed run's configuration contradicts the saved one."""


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file (recorded in manifests so regenerated files can be checked)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json(path: Path, obj: dict) -> None:
    """Write JSON atomically so a kill never leaves a half-written manifest."""
    _atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode())


def make_model(env_id: str, seed: int, buffer_size: int, learning_starts: int):
    """SAC with the rl-zoo MuJoCo settings: 256x256 nets, lr 3e-4, batch 256, auto entropy."""
    from sbx import SAC

    env = gym.make(env_id)
    return SAC(
        "MlpPolicy",
        env,
        buffer_size=buffer_size,
        learning_starts=learning_starts,
        seed=seed,
        verbose=0,
    )


def actor_weights(model) -> dict[str, np.ndarray]:
    """Actor parameters in the layout `NumpyActor` reads."""
    params = model.policy.actor_state.params["params"]
    names = sorted((k for k in params if k.startswith("Dense_")), key=lambda k: int(k[6:]))
    hidden, mean, logstd = names[:-2], names[-2], names[-1]
    out: dict[str, np.ndarray] = {"n_hidden": np.array(len(hidden))}
    for i, name in enumerate(hidden):
        out[f"W{i}"] = np.asarray(params[name]["kernel"], np.float32)
        out[f"b{i}"] = np.asarray(params[name]["bias"], np.float32)
    out["W_mean"] = np.asarray(params[mean]["kernel"], np.float32)
    out["b_mean"] = np.asarray(params[mean]["bias"], np.float32)
    out["W_logstd"] = np.asarray(params[logstd]["kernel"], np.float32)
    out["b_logstd"] = np.asarray(params[logstd]["bias"], np.float32)
    out["action_low"] = np.asarray(model.action_space.low, np.float32)
    out["action_high"] = np.asarray(model.action_space.high, np.float32)
    return out


def evaluate(actor: NumpyActor, env_id: str, episodes: int, seed: int, stochastic: bool) -> list[float]:
    """Undiscounted episode returns of the numpy actor on fresh seeded episodes."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed) if stochastic else None
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(actor.act(obs, rng))
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


def save_checkpoint(model, ckpt_dir: Path, extra: dict) -> None:
    """Write all training state; the replay buffer first so state.pkl marks a complete checkpoint."""
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    rb = model.replay_buffer
    n = rb.buffer_size if rb.full else rb.pos
    arrays = {f: getattr(rb, f)[:n] for f in REPLAY_FIELDS}
    tmp = ckpt_dir / "replay.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, ckpt_dir / "replay.npz")
    state = {
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "episode_num": model._episode_num,
        "actor_state": serialization.to_state_dict(model.policy.actor_state),
        "qf_state": serialization.to_state_dict(model.policy.qf_state),
        "ent_coef_state": serialization.to_state_dict(model.ent_coef_state),
        "key": np.asarray(model.key),
        "policy_key": np.asarray(model.policy.key),
        "policy_noise_key": np.asarray(model.policy.noise_key),
        "action_space_rng": model.action_space.np_random.bit_generator.state,
        "replay_n": n,
        **extra,
    }
    state = jax.tree_util.tree_map(lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, state)
    _atomic_write_bytes(ckpt_dir / "state.pkl", pickle.dumps(state))


def load_checkpoint(model, ckpt_dir: Path) -> dict:
    """Restore what `save_checkpoint` wrote into a freshly built model; returns the state dict."""
    state = pickle.loads((ckpt_dir / "state.pkl").read_bytes())
    with np.load(ckpt_dir / "replay.npz") as z:
        arrays = {f: z[f] for f in REPLAY_FIELDS}
    rb = model.replay_buffer
    n = state["replay_n"]
    if n > rb.buffer_size:
        raise TrainConfigError(f"checkpoint holds {n} transitions, buffer holds {rb.buffer_size}")
    for f in REPLAY_FIELDS:
        if arrays[f].shape[0] != n:
            raise TrainConfigError(f"replay field {f} has {arrays[f].shape[0]} rows, expected {n}")
        getattr(rb, f)[:n] = arrays[f]
    rb.pos, rb.full = n % rb.buffer_size, n == rb.buffer_size
    model.policy.actor_state = serialization.from_state_dict(model.policy.actor_state, state["actor_state"])
    model.policy.qf_state = serialization.from_state_dict(model.policy.qf_state, state["qf_state"])
    model.ent_coef_state = serialization.from_state_dict(model.ent_coef_state, state["ent_coef_state"])
    model.key = jax.numpy.asarray(state["key"])
    model.policy.key = jax.numpy.asarray(state["policy_key"])
    model.policy.noise_key = jax.numpy.asarray(state["policy_noise_key"])
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    model.num_timesteps = state["num_timesteps"]
    model._n_updates = state["n_updates"]
    model._episode_num = state["episode_num"]
    return state


def rollback_manifest(manifest: dict, n: int, episode_open: bool) -> None:
    """Bring a manifest back to a checkpoint holding `n` transitions, in place.

    Entries past the checkpoint (written before a kill) describe steps that will be redone.
    An episode still open at the checkpoint is cut by the resume: its position is recorded so
    that medium-replay ends that episode there, as a truncation.
    """
    manifest["episodes"] = [e for e in manifest["episodes"] if e["end_step"] <= n]
    manifest["snapshots"] = [s for s in manifest["snapshots"] if s["step"] <= n]
    manifest["resume_cuts"] = [c for c in manifest["resume_cuts"] if c < n]
    if episode_open:
        manifest["resume_cuts"].append(n)


def train(args: argparse.Namespace) -> dict:
    """Train (or resume) until `args.steps`; returns the manifest."""
    from stable_baselines3.common.callbacks import BaseCallback

    out = Path(args.out).resolve()
    (out / "snapshots").mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    config = {
        "env": args.env,
        "seed": args.seed,
        "algorithm": "SAC (sbx-rl 0.28.0, JAX), MlpPolicy 256x256, lr 3e-4, batch 256, "
        "gamma 0.99, tau 0.005, auto entropy, 1 update per env step",
        "learning_starts": args.learning_starts,
        "ckpt_every": args.ckpt_every,
        "eval_episodes": args.eval_episodes,
    }
    family(args.env)  # typed error for unsupported environments before any work
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else None
    if manifest is not None:
        for k in ("env", "seed", "learning_starts", "ckpt_every"):
            if manifest["config"][k] != config[k]:
                raise TrainConfigError(
                    f"{out} was trained with {k}={manifest['config'][k]!r}, asked {config[k]!r}"
                )
    else:
        manifest = {"config": config, "snapshots": [], "episodes": [], "resume_cuts": []}
    manifest["target_steps"] = args.steps

    model = make_model(args.env, args.seed, args.steps, args.learning_starts)
    ckpt_dir = out / "ckpt"
    if (ckpt_dir / "state.pkl").exists():
        state = load_checkpoint(model, ckpt_dir)
        n = state["replay_n"]
        rollback_manifest(manifest, n, n > 0 and not model.replay_buffer.dones[n - 1].any())
        # Fresh env seed per resume point keeps resumed runs reproducible.
        model.env.seed(args.seed + 1 + model.num_timesteps)
        log.info("resumed %s at step %d", args.env, model.num_timesteps)
    episodes = manifest["episodes"]

    class EpisodeLog(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    episodes.append(
                        {
                            "end_step": int(self.num_timesteps),
                            "return": float(info["episode"]["r"]),
                            "length": int(info["episode"]["l"]),
                        }
                    )
            return True

    callback = EpisodeLog()
    while model.num_timesteps < args.steps:
        t0, s0 = time.time(), model.num_timesteps
        chunk = min(args.ckpt_every - s0 % args.ckpt_every, args.steps - s0)
        model.learn(total_timesteps=chunk, reset_num_timesteps=False, callback=callback)
        step = model.num_timesteps
        sps = (step - s0) / max(time.time() - t0, 1e-9)
        weights = actor_weights(model)
        snap = out / "snapshots" / f"actor_{step:07d}.npz"
        np.savez(snap, **weights)
        actor = NumpyActor(weights)
        stoch = evaluate(actor, args.env, args.eval_episodes, 10_000 + step, stochastic=True)
        det = evaluate(actor, args.env, args.eval_episodes, 20_000 + step, stochastic=False)
        entry = {
            "step": step,
            "file": f"snapshots/{snap.name}",
            "sha256": sha256_file(snap),
            "eval_stochastic": stoch,
            "eval_deterministic": det,
            "mean_stochastic": float(np.mean(stoch)),
            "mean_deterministic": float(np.mean(det)),
            "normalized_stochastic": normalized_score(args.env, float(np.mean(stoch))),
            "normalized_deterministic": normalized_score(args.env, float(np.mean(det))),
            "train_steps_per_s": sps,
        }
        manifest["snapshots"].append(entry)
        manifest["checkpoint_step"] = step
        manifest["finished"] = step >= args.steps
        # Manifest before checkpoint: a kill in between resumes from the older checkpoint, and
        # the resume drops the manifest entries past it.
        write_json(manifest_path, manifest)
        save_checkpoint(model, ckpt_dir, {})
        log.info(
            "%s step %d: eval stochastic %.1f (norm %.1f) deterministic %.1f, %.1f steps/s",
            args.env, step, entry["mean_stochastic"], entry["normalized_stochastic"],
            entry["mean_deterministic"], sps,
        )
    manifest["finished"] = True
    write_json(manifest_path, manifest)
    return manifest


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="Gymnasium id, e.g. HalfCheetah-v5")
    p.add_argument("--steps", type=int, required=True, help="total env steps (budget)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, snapshots, manifest)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt-every", type=int, default=10_000)
    p.add_argument("--learning-starts", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    args = p.parse_args(argv)
    if args.steps <= 0 or args.ckpt_every <= 0 or args.eval_episodes <= 0:
        p.error("--steps, --ckpt-every and --eval-episodes must be positive")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    train(args)


if __name__ == "__main__":
    main()
