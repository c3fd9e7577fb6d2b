"""Build D4RL-recipe datasets in Minari's layout from a SAC run (or a committed policy snapshot).

Kinds (D4RL's recipe):
  medium         rollouts of the first snapshot whose stochastic evaluation reaches the
                 D4RL-medium-like level of `data.envs.MEDIUM_TARGETS`
  medium-replay  the SAC replay buffer up to that snapshot's step
  expert         rollouts of the final snapshot of a finished run
  medium-expert  the medium episodes followed by the expert episodes

Rollouts sample the stochastic policy (tanh of a Gaussian sample), as D4RL's collection did;
`--deterministic` rolls out the mean action instead. Each build writes a manifest (behaviour
policy, seeds, sizes, sha256 hashes, return statistics) next to the dataset and, with
`--policy-dir`, copies the policy snapshot and the manifest there for committing.

Run from `models/`:  python -m data.build_dataset --env HalfCheetah-v5 --kind medium \
    --run ../data/sac/HalfCheetah-v5 --minari-root ../data/minari --policy-dir policies
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from data.actor import NumpyActor
from data.envs import D4RL_REF_SCORES, MEDIUM_TARGETS, family, normalized_score
from data.reader import load_minari
from data.train_sac import sha256_file, write_json

log = logging.getLogger("build_dataset")

KINDS = ("medium", "medium-replay", "expert", "medium-expert")
# Default seeds per kind, so medium and expert rollouts never share episode seeds.
DEFAULT_SEEDS = {"medium": 1_000_000, "expert": 2_000_000}
DEFAULT_TRANSITIONS = 200_000
# Where the small files that regenerate the datasets are committed.
POLICY_DIR = Path(__file__).resolve().parents[1] / "policies"


class BuildError(RuntimeError):
    """Raised when a dataset cannot be built from what the run directory holds."""


@dataclass
class Episode:
    """One episode in Minari's convention: T+1 observations, T of everything else."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    seed: int | None = None


def dataset_id(env_id: str, kind: str, version: int = 0) -> str:
    """Minari id `pbs/<family>/<kind>-v<k>`, mirroring Minari's own `mujoco/<env>/<kind>-v0`."""
    return f"pbs/{family(env_id)}/{kind}-v{version}"


def load_run_manifest(run: Path) -> dict:
    """The SAC run's manifest (snapshots and their evaluations)."""
    path = run / "manifest.json"
    if not path.is_file():
        raise BuildError(f"{path} does not exist: train with data.train_sac first")
    return json.loads(path.read_text())


def choose_medium(env_id: str, manifest: dict) -> dict:
    """First snapshot whose stochastic evaluation reaches the medium target level."""
    target = MEDIUM_TARGETS[family(env_id)]
    for snap in manifest["snapshots"]:
        if snap["normalized_stochastic"] >= target:
            return snap
    best = max(manifest["snapshots"], key=lambda s: s["normalized_stochastic"], default=None)
    seen = "no snapshots yet" if best is None else (
        f"best so far {best['normalized_stochastic']:.1f} at step {best['step']}"
    )
    raise BuildError(f"no {env_id} snapshot reached the medium level {target} yet ({seen})")


def choose_expert(env_id: str, manifest: dict) -> dict:
    """The final snapshot of a finished run (D4RL's expert is the fully trained policy)."""
    if not manifest.get("finished") or not manifest["snapshots"]:
        raise BuildError(
            f"the {env_id} run is not finished (checkpoint at step "
            f"{manifest.get('checkpoint_step', 0)} of {manifest.get('target_steps')})"
        )
    return manifest["snapshots"][-1]


def rollout(
    actor: NumpyActor, env_id: str, transitions: int, seed: int, stochastic: bool
) -> list[Episode]:
    """Exactly `transitions` steps of fresh seeded episodes; the budget cut is a truncation."""
    env = gym.make(env_id)
    if env.observation_space.shape[0] != actor.obs_dim or env.action_space.shape[0] != actor.act_dim:
        raise BuildError(
            f"policy is {actor.obs_dim}->{actor.act_dim}, {env_id} is "
            f"{env.observation_space.shape[0]}->{env.action_space.shape[0]}"
        )
    rng = np.random.default_rng(seed) if stochastic else None
    episodes: list[Episode] = []
    left, k = transitions, 0
    while left > 0:
        ep_seed = seed + k
        obs, _ = env.reset(seed=ep_seed)
        o, a, r, te, tr = [obs], [], [], [], []
        while True:
            act = actor.act(obs, rng)
            obs, rew, term, trunc, _ = env.step(act)
            left -= 1
            o.append(obs)
            a.append(act)
            r.append(rew)
            te.append(term)
            tr.append(trunc or (left == 0 and not term))
            if term or tr[-1]:
                break
        episodes.append(
            Episode(
                np.asarray(o, np.float64), np.asarray(a, np.float32), np.asarray(r, np.float64),
                np.asarray(te, bool), np.asarray(tr, bool), ep_seed,
            )
        )
        k += 1
    env.close()
    return episodes


def replay_episodes(run: Path, upto: int, cuts: list[int]) -> list[Episode]:
    """Split the first `upto` replay-buffer transitions into episodes.

    An episode ends where SAC's buffer says done; a timeout is a truncation, anything else a
    termination. Resume points (`cuts`) and the `upto` boundary end an episode as truncations.
    """
    with np.load(run / "ckpt" / "replay.npz") as z:
        if z["observations"].shape[0] < upto:
            raise BuildError(f"replay buffer holds {z['observations'].shape[0]} < {upto} steps")
        obs = z["observations"][:upto, 0]
        nxt = z["next_observations"][:upto, 0]
        act = z["actions"][:upto, 0]
        rew = z["rewards"][:upto, 0]
        done = z["dones"][:upto, 0] > 0.5
        tout = z["timeouts"][:upto, 0] > 0.5
    ends = set(np.flatnonzero(done).tolist()) | {c - 1 for c in cuts if 0 < c <= upto} | {upto - 1}
    episodes, start = [], 0
    for end in sorted(ends):
        sl = slice(start, end + 1)
        term = done[sl] & ~tout[sl]
        trunc = np.zeros(end + 1 - start, bool)
        trunc[-1] = not term[-1]
        episodes.append(
            Episode(
                np.concatenate([obs[sl], nxt[end : end + 1]]).astype(np.float64),
                act[sl].astype(np.float32), rew[sl].astype(np.float64), term, trunc,
            )
        )
        start = end + 1
    return episodes


def episodes_from_minari(path: Path) -> list[Episode]:
    """Re-read a dataset this module wrote (for medium-expert)."""
    out = []
    for ep in load_minari(path):
        obs = np.concatenate([ep["observations"], ep["next_observations"][-1:]])
        out.append(Episode(obs, ep["actions"], ep["rewards"], ep["terminals"], ep["timeouts"]))
    return out


def return_stats(env_id: str, episodes: list[Episode]) -> dict:
    """Return statistics, raw and D4RL-normalised, over all episodes and over whole ones.

    Whole episodes are those that ended by termination or the env's time limit, not by the
    dataset budget or a resume cut (their returns are comparable with evaluation returns).
    """
    limit = gym.spec(env_id).max_episode_steps

    def stats(rets: list[float]) -> dict:
        if not rets:
            return {"count": 0}
        arr = np.asarray(rets)
        norm = np.array([normalized_score(env_id, x) for x in rets])
        return {
            "count": len(rets), "mean": float(arr.mean()), "std": float(arr.std()),
            "min": float(arr.min()), "max": float(arr.max()),
            "normalized_mean": float(norm.mean()), "normalized_std": float(norm.std()),
        }

    whole = [
        e for e in episodes if e.terminations[-1] or len(e.rewards) == limit
    ]
    return {
        "all_episodes": stats([float(e.rewards.sum()) for e in episodes]),
        "whole_episodes": stats([float(e.rewards.sum()) for e in whole]),
    }


def content_sha256(episodes: list[Episode]) -> str:
    """Hash of the array contents, independent of HDF5 file layout."""
    h = hashlib.sha256()
    for e in episodes:
        for arr in (e.observations, e.actions, e.rewards, e.terminations, e.truncations):
            h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def write_minari(
    root: Path, ds_id: str, env_id: str, episodes: list[Episode], description: str
) -> Path:
    """Write with Minari's own `create_dataset_from_buffers`; returns the dataset directory."""
    os.environ["MINARI_DATASETS_PATH"] = str(root.resolve())
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i, seed=e.seed, observations=e.observations, actions=e.actions,
            rewards=e.rewards, terminations=e.terminations, truncations=e.truncations,
        )
        for i, e in enumerate(episodes)
    ]
    lo, hi = D4RL_REF_SCORES[family(env_id)]
    minari.create_dataset_from_buffers(
        dataset_id=ds_id, buffer=buffers, env=env_id, eval_env=env_id, algorithm_name="SAC (sbx-rl)",
        author="pbs", code_permalink="models/data/build_dataset.py",
        ref_min_score=lo, ref_max_score=hi, description=description,
        requirements=["gymnasium[mujoco]==1.4.0", "mujoco==3.17.0"],
    )
    return root.resolve() / ds_id


def build(args: argparse.Namespace) -> dict:
    """Build one dataset; returns its manifest."""
    env_id, kind = args.env, args.kind
    root = Path(args.minari_root)
    ds_id = args.dataset_id or dataset_id(env_id, kind)
    ds_dir = root.resolve() / ds_id
    if ds_dir.exists():
        if args.skip_existing:
            log.info("%s exists, skipping", ds_dir)
            return json.loads((ds_dir / "manifest.json").read_text())
        raise BuildError(f"{ds_dir} already exists (remove it or pass --skip-existing)")
    if kind == "medium-replay" and args.transitions is not None:
        raise BuildError("medium-replay's size is the medium snapshot's step; drop --transitions")
    run = Path(args.run) if args.run else None
    manifest: dict = {"dataset_id": ds_id, "env": env_id, "kind": kind}
    policy_file: Path | None = None

    if kind in ("medium", "expert"):
        if args.policy:
            policy_file = Path(args.policy)
            manifest["behaviour_policy"] = {"file": str(policy_file), "sha256": sha256_file(policy_file)}
        else:
            if run is None:
                raise BuildError(f"{kind} needs --run (a SAC run directory) or --policy")
            m = load_run_manifest(run)
            snap = choose_medium(env_id, m) if kind == "medium" else choose_expert(env_id, m)
            policy_file = run / snap["file"]
            if sha256_file(policy_file) != snap["sha256"]:
                raise BuildError(f"{policy_file} does not match the hash in the run manifest")
            manifest["behaviour_policy"] = {
                "sac_step": snap["step"], "sha256": snap["sha256"],
                "eval_normalized_stochastic": snap["normalized_stochastic"],
                "eval_normalized_deterministic": snap["normalized_deterministic"],
                "sac_config": m["config"],
            }
            if kind == "medium":
                manifest["behaviour_policy"]["medium_target_normalized"] = MEDIUM_TARGETS[family(env_id)]
        seed = DEFAULT_SEEDS[kind] if args.seed is None else args.seed
        transitions = DEFAULT_TRANSITIONS if args.transitions is None else args.transitions
        if transitions <= 0:
            raise BuildError("--transitions must be positive")
        stochastic = not args.deterministic
        manifest.update(
            {"seed": seed, "episode_seeds": f"seed + episode index", "stochastic": stochastic}
        )
        episodes = rollout(NumpyActor.load(policy_file), env_id, transitions, seed, stochastic)
    elif kind == "medium-replay":
        if run is None:
            raise BuildError("medium-replay needs --run (the SAC run directory with its buffer)")
        m = load_run_manifest(run)
        snap = choose_medium(env_id, m)
        episodes = replay_episodes(run, snap["step"], m.get("resume_cuts", []))
        manifest["behaviour_policy"] = {
            "sac_replay_up_to_step": snap["step"], "medium_snapshot_sha256": snap["sha256"],
            "sac_config": m["config"], "resume_cuts": m.get("resume_cuts", []),
        }
    else:  # medium-expert
        parts = []
        for sub in ("medium", "expert"):
            sub_dir = root.resolve() / dataset_id(env_id, sub)
            if not sub_dir.exists():
                raise BuildError(f"medium-expert needs {sub_dir}; build {sub} first")
            parts.append(json.loads((sub_dir / "manifest.json").read_text()))
            manifest.setdefault("parts", []).append(
                {"dataset_id": parts[-1]["dataset_id"], "content_sha256": parts[-1]["content_sha256"]}
            )
        episodes = episodes_from_minari(root.resolve() / dataset_id(env_id, "medium"))
        episodes += episodes_from_minari(root.resolve() / dataset_id(env_id, "expert"))

    description = f"D4RL-recipe {kind} dataset for {env_id}, generated by models/data"
    write_minari(root, ds_id, env_id, episodes, description)
    manifest.update(
        {
            "transitions": int(sum(len(e.rewards) for e in episodes)),
            "episodes": len(episodes),
            "content_sha256": content_sha256(episodes),
            "main_data_sha256": sha256_file(ds_dir / "data" / "main_data.hdf5"),
            "main_data_bytes": (ds_dir / "data" / "main_data.hdf5").stat().st_size,
            "returns": return_stats(env_id, episodes),
        }
    )
    write_json(ds_dir / "manifest.json", manifest)
    if args.policy_dir:
        dest = Path(args.policy_dir) / family(env_id)
        dest.mkdir(parents=True, exist_ok=True)
        if policy_file is not None and not args.policy:
            shutil.copyfile(policy_file, dest / f"{kind}.npz")
        if run is not None:
            # The run's learning curve (every snapshot's evaluation) travels with the policies.
            shutil.copyfile(run / "manifest.json", dest / "sac_run.json")
        write_json(dest / f"{kind}.dataset.json", manifest)
    log.info(
        "%s: %d transitions, %d episodes, whole-episode return %s",
        ds_id, manifest["transitions"], manifest["episodes"],
        manifest["returns"]["whole_episodes"].get("mean"),
    )
    return manifest


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True)
    p.add_argument("--kind", required=True, choices=KINDS)
    p.add_argument("--run", help="SAC run directory written by data.train_sac")
    p.add_argument("--policy", help="actor .npz to roll out instead of a run's snapshot")
    p.add_argument("--transitions", type=int, help=f"rollout size (default {DEFAULT_TRANSITIONS})")
    p.add_argument("--seed", type=int, help="rollout seed (defaults per kind)")
    p.add_argument("--deterministic", action="store_true", help="roll out the mean action")
    p.add_argument("--minari-root", required=True, help="MINARI_DATASETS_PATH to write into")
    p.add_argument("--dataset-id", help="Minari id (default pbs/<env>/<kind>-v0)")
    p.add_argument(
        "--policy-dir", default=str(POLICY_DIR),
        help="copy the policy and manifest to <dir>/<env>/ for committing (default models/policies)",
    )
    p.add_argument("--no-policy-dir", action="store_true", help="do not copy them anywhere")
    p.add_argument("--skip-existing", action="store_true", help="do nothing if the dataset exists")
    args = p.parse_args(argv)
    if args.no_policy_dir:
        args.policy_dir = None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    family(args.env)
    try:
        build(args)
    except BuildError as e:
        p.exit(2, f"build_dataset: error: {e}\n")


if __name__ == "__main__":
    main()
