"""The one dataset reader (data.reader) on both layouts, and training reading through it.

References: the arrays written into the small files here (cast with numpy's own astype), and
D4RL's split rule (an episode ends after every step flagged terminal or timeout)."""

import h5py
import numpy as np
import pytest

from conftest import tiny_config
from data import reader
from tt.dataset import TRAINING_DROP_INCOMPLETE, DatasetError, load_episodes, make_windows
from tt.train import Trainer


def flat_table(lengths, rng, incomplete=0):
    """A D4RL flat table in float64: episodes of `lengths` (the first one's last step carries a
    terminal and a timeout, the others a timeout only), then `incomplete` unflagged rows."""
    n = sum(lengths) + incomplete
    data = {
        "observations": rng.standard_normal((n, 3)),
        "actions": rng.standard_normal((n, 2)),
        "rewards": rng.standard_normal(n),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    }
    ends = np.cumsum(lengths) - 1
    data["terminals"][ends[0]] = True
    data["timeouts"][ends] = True
    return data


def write_flat(path, data):
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f.create_dataset(k, data=v)
    return path


def test_d4rl_flags_float32_and_incomplete_episode(tmp_path):
    data = flat_table([4, 5], np.random.default_rng(0), incomplete=3)
    path = write_flat(tmp_path / "d4rl.hdf5", data)
    kept = reader.load(path, drop_incomplete=False)
    dropped = reader.load(path, drop_incomplete=True)
    assert [len(e["rewards"]) for e in kept] == [4, 5, 3]
    assert [len(e["rewards"]) for e in dropped] == [4, 5]
    # both flags on one step: a termination, not a timeout
    assert kept[0]["terminals"][-1] and not kept[0]["timeouts"].any()
    assert kept[1]["timeouts"][-1] and not kept[1]["terminals"].any()
    assert not (kept[2]["terminals"].any() or kept[2]["timeouts"].any())
    for k in ("observations", "actions", "rewards"):
        assert all(e[k].dtype == np.float32 for e in kept), k
        np.testing.assert_array_equal(np.concatenate([e[k] for e in kept]), data[k].astype(np.float32))
    # tt.dataset reads through the same reader
    via_tt = load_episodes(path, drop_incomplete=True)
    assert len(via_tt) == 2
    for a, b in zip(via_tt, dropped):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_minari_flags_and_float32(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "ds" / "data" / "main_data.hdf5"
    path.parent.mkdir(parents=True)
    written = []
    with h5py.File(path, "w") as f:
        for i, t in enumerate((6, 4)):
            ep = {
                "observations": rng.standard_normal((t + 1, 3)),
                "actions": rng.standard_normal((t, 2)),
                "rewards": rng.standard_normal(t),
                "terminations": np.r_[np.zeros(t - 1, bool), i == 0],
                "truncations": np.r_[np.zeros(t - 1, bool), True],
            }
            g = f.create_group(f"episode_{i}")
            for k, v in ep.items():
                g.create_dataset(k, data=v)
            written.append(ep)
    eps = reader.load(tmp_path / "ds", drop_incomplete=True)
    assert [len(e["rewards"]) for e in eps] == [6, 4]
    assert eps[0]["terminals"][-1] and not eps[0]["timeouts"].any()
    assert eps[1]["timeouts"][-1] and not eps[1]["terminals"].any()
    for e, w in zip(eps, written):
        np.testing.assert_array_equal(e["observations"], w["observations"][:-1].astype(np.float32))
        np.testing.assert_array_equal(e["next_observations"], w["observations"][1:].astype(np.float32))
        np.testing.assert_array_equal(e["actions"], w["actions"].astype(np.float32))
        np.testing.assert_array_equal(e["rewards"], w["rewards"].astype(np.float32))
    # the same file, named directly, reads the same
    assert len(reader.load(path, drop_incomplete=False)) == 2


def test_training_windows_come_from_the_reader(tmp_path):
    # 5 whole episodes and 30 unflagged rows: 280 rows, a valid size for V = 10 (p = 28)
    data = flat_table([50] * 5, np.random.default_rng(2), incomplete=30)
    path = write_flat(tmp_path / "train.hdf5", data)
    trainer = Trainer(path, tmp_path / "out", tiny_config())
    eps = reader.load(path, drop_incomplete=TRAINING_DROP_INCOMPLETE)
    assert len(trainer.train_idx) + len(trainer.held_idx) == len(eps) == 6  # the incomplete episode kept
    assert trainer.n_transitions == 280
    cfg = trainer.cfg
    for idx, w in ((trainer.train_idx, trainer.train_w), (trainer.held_idx, trainer.held_w)):
        ref = make_windows([eps[i] for i in idx], trainer.disc, cfg.discount, cfg.penalty, cfg.seq_len)
        np.testing.assert_array_equal(w.tokens, ref.tokens)
        np.testing.assert_array_equal(w.starts, ref.starts)
    # edges of the observation columns are order statistics of float32 values (float64 input cast)
    obs_edges = trainer.disc.edges[:, :3]
    np.testing.assert_array_equal(obs_edges.astype(np.float32).astype(np.float64), obs_edges)
    assert not np.array_equal(data["observations"].astype(np.float32), data["observations"])


def test_errors_name_the_file(tmp_path):
    bad = tmp_path / "notes.hdf5"
    bad.write_text("not hdf5")
    with pytest.raises(reader.DatasetFormatError, match="notes.hdf5.*not a readable HDF5"):
        reader.load(bad, drop_incomplete=False)
    assert issubclass(reader.DatasetFormatError, DatasetError)
    with h5py.File(tmp_path / "short.hdf5", "w") as f:
        g = f.create_group("episode_0")
        g["observations"] = np.zeros((3, 2))  # T+1 = 3, but 3 actions
        g["actions"] = np.zeros((3, 1))
        g["rewards"] = np.zeros(3)
        g["terminations"] = np.zeros(3, bool)
        g["truncations"] = np.zeros(3, bool)
    with pytest.raises(DatasetError, match="short.hdf5:episode_0: expected T\\+1 observations"):
        load_episodes(tmp_path / "short.hdf5", drop_incomplete=False)
