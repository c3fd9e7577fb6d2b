"""Dataset reading and TT's training windows, against direct re-statements of TT's rules."""

import numpy as np
import pytest

from conftest import synthetic_episodes, write_d4rl
from tt.dataset import (
    DatasetError,
    fit_discretizer,
    joined_rows,
    load_episodes,
    make_windows,
    split_episodes,
    value_targets,
)


def test_minari_and_d4rl_give_the_same_episodes(synthetic_dataset, tmp_path):
    a = load_episodes(synthetic_dataset, drop_incomplete=False)
    b = load_episodes(write_d4rl(tmp_path / "flat.hdf5", synthetic_episodes()), drop_incomplete=False)
    assert len(a) == len(b) == 6
    for x, y in zip(a, b):
        for k in ("observations", "actions", "rewards", "terminals", "timeouts"):
            np.testing.assert_array_equal(x[k], y[k])
    assert a[2]["terminals"][-1] and not a[2]["timeouts"][-1] and a[0]["timeouts"][-1]


def test_value_targets_direct_sum_and_penalty():
    rng = np.random.default_rng(0)
    r = rng.standard_normal(30)
    g = 0.99
    direct = [sum(g ** (k - 1) * r[t + k] for k in range(1, 30 - t)) for t in range(30)]
    np.testing.assert_allclose(value_targets(r, g), direct, rtol=1e-12, atol=1e-12)
    ep = {"observations": np.zeros((30, 1)), "actions": np.zeros((30, 1)), "rewards": r,
          "terminals": np.r_[np.zeros(29, bool), True]}
    rows = joined_rows(ep, g, -100.0)
    assert rows[-1, -2] == -100.0
    assert rows[28, -1] == pytest.approx(-100.0) and rows[27, -1] == pytest.approx(r[28] - 99.0)


def test_windows_match_tt_getitem(synthetic_dataset):
    eps = load_episodes(synthetic_dataset, drop_incomplete=False)
    disc = fit_discretizer(eps, 10)
    seq = 4
    w = make_windows(eps, disc, seq_len=seq)
    assert len(w) == sum(len(ep["rewards"]) - 1 for ep in eps)
    x, y, m = w.batch(np.arange(len(w)))
    d = disc.dim
    k = 0
    for ep in eps:
        joined = joined_rows(ep, 0.99, -100.0)
        t = len(joined)
        padded = np.concatenate([joined, np.zeros((seq - 1, d))])
        for start in range(t - 1):
            rows = np.arange(start, start + seq)
            real = rows < t
            tok = disc.discretize(padded[rows])
            tok[~real] = 10
            flat, mflat = tok.reshape(-1), np.repeat(real, d)
            assert np.array_equal(x[k], flat[:-1]) and np.array_equal(y[k], flat[1:])
            assert np.array_equal(m[k], mflat[:-1].astype(np.float32))
            k += 1
    assert k == len(w)


def test_split_and_errors(tmp_path):
    tr, held = split_episodes(20, 0.1, 0)
    assert len(held) == 2 and len(tr) == 18 and not set(tr) & set(held)
    with pytest.raises(DatasetError):
        split_episodes(1, 0.1, 0)
    with pytest.raises(DatasetError, match="does not exist"):
        load_episodes(tmp_path / "nope", drop_incomplete=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="main_data.hdf5"):
        load_episodes(tmp_path / "empty", drop_incomplete=False)
