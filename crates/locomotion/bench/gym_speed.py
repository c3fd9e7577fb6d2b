"""Gymnasium side of the locomotion speed benchmark (benches/locomotion.rs runs it).

Steps each environment with pre-drawn float32 actions uniform in [-1, 1], resetting when an
episode ends, exactly as the Rust side does, and prints one JSON object per environment:
{"env": id, "steps_per_s": best wall-clock rate, "cpu_steps_per_s": best rate per second of
this thread's CPU time} (CPU time is what stays comparable on a busy shared machine).

Usage: gym_speed.py --steps N --repeats R ENV_ID [ENV_ID ...]
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np


def steps_per_second(env_id, steps, seed):
    env = gym.make(env_id, disable_env_checker=True)
    dim = env.action_space.shape[0]
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, dim)).astype(np.float32)
    env.reset(seed=seed)
    start, start_cpu = time.perf_counter(), time.thread_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed, elapsed_cpu = time.perf_counter() - start, time.thread_time() - start_cpu
    env.close()
    return steps / elapsed, steps / elapsed_cpu


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("envs", nargs="+")
    args = parser.parse_args()
    for env_id in args.envs:
        rates = [steps_per_second(env_id, args.steps, r) for r in range(args.repeats)]
        wall = max(r[0] for r in rates)
        cpu = max(r[1] for r in rates)
        print(json.dumps({"env": env_id, "steps_per_s": wall, "cpu_steps_per_s": cpu}), flush=True)


if __name__ == "__main__":
    main()
