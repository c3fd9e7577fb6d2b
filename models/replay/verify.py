"""Replays every record of a results directory in Gymnasium and checks it bit for bit.

Each record made since records kept them holds the start state after the seeded reset (`qpos`,
`qvel`) and every executed action as exact float64. The replay makes the record's environment
with the record's time limit, sets that state (the project's reset noise does not come from
Gymnasium's RNG, so the state is set rather than re-drawn), steps the actions, and compares each
step's reward with the record's `reward` series, the return (summed in the same order), the
length and how the episode ended. Records without a replay are listed as unverifiable by run id;
they are not failures.

Usage: python -m replay.verify DIR [DIR ...]   (exit status 1 on any mismatch)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np


@dataclass
class Outcome:
    """What the replay of a results directory found."""

    verified: list[str] = field(default_factory=list)
    unverifiable: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)


def records(directory: Path):
    """Every record of `directory` (its `records/*.jsonl`), with its file and line."""
    files = sorted((directory / "records").glob("*.jsonl"))
    if not files:
        raise FileNotFoundError(f"{directory}: no records/*.jsonl")
    for path in files:
        with open(path) as f:
            for number, line in enumerate(f, 1):
                if line.strip():
                    yield path, number, json.loads(line)


def bits(x: float) -> str:
    """`x` with its exact bits, for messages."""
    return f"{x!r} ({np.float64(x).tobytes().hex()})"


def start(env, rep: dict) -> None:
    """Puts `env` in the record's start state (a reset first, so wrappers such as the time
    limit start counting; the state itself is set, not drawn)."""
    env.reset(seed=0)
    env.unwrapped.set_state(np.array(rep["qpos"], dtype=np.float64),
                            np.array(rep["qvel"], dtype=np.float64))


def replay(env, record: dict) -> str | None:
    """Replays `record` in `env`; None when it matches, else the first difference."""
    rep = record["replay"]
    start(env, rep)
    rewards = record["series"].get("reward", [])
    total, steps, ended = 0.0, 0, "time_limit"
    for t, action in enumerate(rep["actions"]):
        _, reward, terminated, truncated, _ = env.step(np.array(action, dtype=np.float64))
        steps += 1
        diverged = record["outcome"] == "diverged" and t + 1 == len(rep["actions"])
        if diverged:
            # The project stops a diverged step and counts no reward for it.
            if math.isfinite(reward):
                return f"step {t}: Gymnasium's reward {bits(reward)} is finite, the record diverged"
            ended = "diverged"
            break
        if t >= len(rewards) or reward != rewards[t]:
            recorded = bits(rewards[t]) if t < len(rewards) else "none"
            return f"step {t}: reward {bits(float(reward))} in Gymnasium, {recorded} in the record"
        total += float(reward)
        if terminated or truncated:
            ended = "terminated" if terminated else "time_limit"
            break
    if steps != record["length"] or steps != len(rep["actions"]):
        return (f"length {steps} in Gymnasium, {record['length']} in the record "
                f"({len(rep['actions'])} actions)")
    if ended != record["outcome"]:
        return f"step {steps - 1}: ended {ended} in Gymnasium, {record['outcome']} in the record"
    if total != record["raw_return"]:
        return f"return {bits(total)} in Gymnasium, {bits(record['raw_return'])} in the record"
    return None


def verify(directories: list[Path]) -> Outcome:
    """Replays every record of `directories`."""
    out = Outcome()
    envs: dict[tuple[str, int], gym.Env] = {}
    for directory in directories:
        for path, number, record in records(directory):
            run = record["run_id"]
            if not record.get("replay"):
                out.unverifiable.append(run)
                continue
            key = (record["env"], int(record["episode_length"]))
            if key not in envs:
                envs[key] = gym.make(key[0], max_episode_steps=key[1], disable_env_checker=True)
            problem = replay(envs[key], record)
            if problem is None:
                out.verified.append(run)
            else:
                out.mismatches.append(f"run {run} ({path}:{number}): {problem}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="results directories")
    args = parser.parse_args(argv)
    out = verify(args.dirs)
    for m in out.mismatches:
        print(f"MISMATCH {m}")
    if out.unverifiable:
        print(f"unverifiable (recorded before actions were kept): {len(out.unverifiable)} "
              f"records: {' '.join(out.unverifiable)}")
    print(f"gymnasium {gym.__version__}: {len(out.verified)} verified, "
          f"{len(out.mismatches)} mismatched, {len(out.unverifiable)} unverifiable")
    return 1 if out.mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
