"""Shared fixtures: a small random TT exported once per session."""

import sys
import warnings
from argparse import Namespace
from pathlib import Path

import pytest

MODELS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(MODELS))

from tt.export import export_model, save_state  # noqa: E402
from tt.make_test_model import build, synthetic_edges  # noqa: E402

SMALL = dict(observation_dim=3, action_dim=2, vocab=10, layers=2, heads=2, embd=32, block_size=None, seed=0)


@pytest.fixture(scope="session")
def small_model():
    import numpy as np

    model = build(Namespace(**SMALL))
    edges = synthetic_edges(np.random.default_rng(0), model.cfg.transition_dim, SMALL["vocab"])
    return model, edges


@pytest.fixture(scope="session")
def exported(tmp_path_factory, small_model):
    """Directory with model.json, prefill.onnx, decode.onnx, state.pt of the small model."""
    model, edges = small_model
    out = tmp_path_factory.mktemp("small_model")
    save_state(model, out / "state.pt", bin_edges=edges)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_model(model, out, edges, name="small")
    return out


def synthetic_episodes(n_episodes=6, length=60, obs_dim=3, act_dim=2, seed=0):
    """Linear-Gaussian dynamics with a quadratic reward; every third episode ends in a termination."""
    import numpy as np

    rng = np.random.default_rng(seed)
    a_mat = 0.9 * np.eye(obs_dim) + 0.05 * rng.standard_normal((obs_dim, obs_dim))
    b_mat = rng.standard_normal((obs_dim, act_dim))
    episodes = []
    for e in range(n_episodes):
        t = max(1, length - 17) if e % 3 == 2 else length
        obs = np.zeros((t + 1, obs_dim))
        obs[0] = rng.standard_normal(obs_dim)
        act = np.tanh(rng.standard_normal((t, act_dim)))
        for i in range(t):
            obs[i + 1] = a_mat @ obs[i] + 0.1 * b_mat @ act[i] + 0.05 * rng.standard_normal(obs_dim)
        rew = -np.square(obs[1:]).sum(1) - 0.1 * np.square(act).sum(1)
        term = np.zeros(t, bool)
        trunc = np.zeros(t, bool)
        (term if e % 3 == 2 else trunc)[-1] = True
        episodes.append(dict(observations=obs.astype(np.float32), actions=act.astype(np.float32),
                             rewards=rew.astype(np.float32), terminations=term, truncations=trunc))
    return episodes


def write_minari(root, episodes, name="pbs/synthetic/test-v0"):
    """A Minari-layout dataset <root>/<namespace>/<env>/<name>-v<k>/data/main_data.hdf5 (h5py)."""
    import json

    import h5py

    ds = Path(root) / name
    (ds / "data").mkdir(parents=True, exist_ok=True)
    with h5py.File(ds / "data" / "main_data.hdf5", "w") as f:
        for i, ep in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            for k, v in ep.items():
                g.create_dataset(k, data=v)
    (ds / "data" / "metadata.json").write_text(json.dumps({"env_spec": json.dumps({"id": "Synthetic-v0"})}))
    return ds


def write_d4rl(path, episodes):
    """The same episodes as one flat D4RL table (observations without the final row)."""
    import h5py
    import numpy as np

    cat = lambda k: np.concatenate([ep[k] for ep in episodes])
    with h5py.File(path, "w") as f:
        f["observations"] = np.concatenate([ep["observations"][:-1] for ep in episodes])
        f["actions"] = cat("actions")
        f["rewards"] = cat("rewards")
        f["terminals"] = cat("terminations")
        f["timeouts"] = cat("truncations")
    return Path(path)


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    return write_minari(root, synthetic_episodes())


def tiny_config():
    """A training configuration small enough for a few seconds of CPU."""
    from dataclasses import replace

    from tt.train import PRESETS

    return replace(PRESETS["cpu"], vocab_size=10, n_layer=1, n_head=2, n_embd=16, seq_len=3, batch_size=8,
                   epochs=3, steps_per_epoch=4, heldout_fraction=0.34, heldout_windows=16)


@pytest.fixture(scope="session")
def trained(tmp_path_factory, synthetic_dataset):
    """A finished tiny training run with its export: (trainer, directory, model.json)."""
    from tt.train import Trainer

    out = tmp_path_factory.mktemp("trained")
    trainer = Trainer(synthetic_dataset, out, tiny_config())
    trainer.run()
    return trainer, out, trainer.finish("synthetic-tiny", "Synthetic-v0")
