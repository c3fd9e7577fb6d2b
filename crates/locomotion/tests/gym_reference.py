"""Gymnasium side of the locomotion parity test.

Reads a JSON request of episodes (start state and action sequence, float arrays as hex of
little-endian bytes), replays each in Gymnasium from exactly that state, and writes back the
observations, rewards, terminated and truncated flags with every float as its exact bits.

Usage: gym_reference.py REQUEST.json RESPONSE.json
"""

import json
import sys

import gymnasium as gym
import numpy as np


def unhex(text, dtype):
    return np.frombuffer(bytes.fromhex(text), dtype=dtype).copy()


def tohex(values):
    return np.ascontiguousarray(values, dtype="<f8").tobytes().hex()


def replay(env, episode):
    dtype = {"f32": "<f4", "f64": "<f8"}[episode["dtype"]]
    actions = unhex(episode["actions"], dtype).reshape(-1, episode["action_dim"])
    env.reset(seed=0)
    env.unwrapped.set_state(unhex(episode["qpos"], "<f8"), unhex(episode["qvel"], "<f8"))
    obs0 = env.unwrapped._get_obs()
    observations, rewards, terminated, truncated = [], [], [], []
    for action in actions:
        obs, reward, term, trunc, _ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        terminated.append(bool(term))
        truncated.append(bool(trunc))
        if term or trunc:
            break
    return {
        "obs0": tohex(obs0),
        "observations": tohex(np.concatenate(observations)),
        "rewards": tohex(np.array(rewards, dtype=np.float64)),
        "terminated": terminated,
        "truncated": truncated,
    }


def main(request_path, response_path):
    with open(request_path) as f:
        request = json.load(f)
    envs = {}
    results = []
    for episode in request["episodes"]:
        key = (episode["env_id"], episode["max_episode_steps"])
        if key not in envs:
            envs[key] = gym.make(
                key[0], max_episode_steps=key[1], disable_env_checker=True
            )
        results.append(replay(envs[key], episode))
    with open(response_path, "w") as f:
        json.dump({"gymnasium": gym.__version__, "episodes": results}, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
