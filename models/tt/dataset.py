"""Training data for TT: episodes read by `data.reader`, and TT's windows of 10 transitions.

Episodes come from the project's one reader (`data.reader.load`): dicts of numpy arrays with T
rows, observations [T, K], actions [T, M], rewards [T] (float32), terminals [T] (true
termination) and timeouts [T] (truncation, never set on a terminal step). Minari stores T+1
observations; the last one (the state after the final step) is not part of any transition and
is dropped.

Windows follow TT's `SequenceDataset`: every transition row is [obs, act, r, R] with
R_t = sum_{k>=1} gamma^{k-1} r_{t+k} inside the episode (no bootstrap), a true terminal's reward
replaced by the termination penalty (-100) before R is computed. Window starts are 0..T-2 of
each episode; rows past the episode end are stop tokens, and the loss mask is 0 at input
positions that lie past the end.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data.reader import DatasetError, DatasetFormatError, Episode, load, minari_data_file

from .discretizer import QuantileDiscretizer

__all__ = ["DatasetError", "DatasetFormatError", "Episode", "TRAINING_DROP_INCOMPLETE", "load_episodes",
           "dataset_sha256", "value_targets", "joined_rows", "Windows", "make_windows", "fit_discretizer",
           "split_episodes"]

# Training's rule for a D4RL flat file's incomplete last episode (the rows after its last
# terminal or timeout): kept, as TT's loader keeps it. Training only reads `terminals` (the
# penalty), so those rows are treated exactly like a truncated episode, which is what they are
# (cut by the data budget). Calibration and held-out evaluation must use the same rule: the
# episode split tt.train records is a list of episode indices. Minari datasets (ours) store
# whole episodes, so the rule does not change them.
TRAINING_DROP_INCOMPLETE = False


def load_episodes(path: str | Path, *, drop_incomplete: bool) -> list[Episode]:
    """Episodes of a Minari dataset (directory, data/ folder or main_data.hdf5) or a D4RL flat
    HDF5 file, through `data.reader.load`; `drop_incomplete` is the D4RL last-episode rule."""
    path = Path(path)
    if not path.exists():
        raise DatasetFormatError(f"{path} does not exist")
    return load(path, drop_incomplete=drop_incomplete)


def dataset_sha256(path: str | Path) -> str:
    """sha256 of the HDF5 file that holds the data (the Minari main_data.hdf5 for a directory)."""
    path = Path(path)
    file = minari_data_file(path) if path.is_dir() else path
    h = hashlib.sha256()
    with open(file, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def value_targets(rewards: np.ndarray, discount: float) -> np.ndarray:
    """R_t = sum_{k>=1} discount^{k-1} r_{t+k}; R_{T-1} = 0 (TT: no bootstrap past the data)."""
    values = np.zeros(len(rewards), dtype=np.float64)
    for t in range(len(rewards) - 2, -1, -1):
        values[t] = rewards[t + 1] + discount * values[t + 1]
    return values


def joined_rows(ep: Episode, discount: float, penalty: float | None) -> np.ndarray:
    """[T, D] rows [obs, act, r, R] of one episode, the terminal reward replaced by `penalty`."""
    rewards = np.asarray(ep["rewards"], dtype=np.float64).copy()
    if penalty is not None:
        rewards[np.asarray(ep["terminals"], bool)] = penalty
    obs = np.asarray(ep["observations"], dtype=np.float64)
    act = np.asarray(ep["actions"], dtype=np.float64)
    if obs.ndim != 2 or act.ndim != 2 or len(obs) != len(rewards) or len(act) != len(rewards):
        raise DatasetError(
            f"episode arrays disagree: observations {obs.shape}, actions {act.shape}, rewards {rewards.shape}"
        )
    return np.column_stack([obs, act, rewards, value_targets(rewards, discount)])


@dataclass
class Windows:
    """Discretized episodes laid end to end, each followed by seq_len-1 stop rows, plus window starts."""

    tokens: np.ndarray  # [rows, D] int64, stop token V in padding rows
    real: np.ndarray  # [rows] bool, False in padding rows
    starts: np.ndarray  # [n_windows] row index of each window's first transition
    seq_len: int

    def __len__(self) -> int:
        return len(self.starts)

    def batch(self, which: np.ndarray):
        """X, Y [B, seq_len*D - 1] int64 and loss mask [B, seq_len*D - 1] float32, as TT's __getitem__."""
        rows = self.starts[which][:, None] + np.arange(self.seq_len)
        tok = self.tokens[rows].reshape(len(which), -1)
        d = self.tokens.shape[1]
        mask = np.repeat(self.real[rows], d, axis=1)
        return tok[:, :-1], tok[:, 1:], mask[:, :-1].astype(np.float32)


def make_windows(
    episodes: list[Episode],
    disc: QuantileDiscretizer,
    discount: float = 0.99,
    penalty: float | None = -100.0,
    seq_len: int = 10,
) -> Windows:
    tokens, real, starts = [], [], []
    row = 0
    for ep in episodes:
        joined = joined_rows(ep, discount, penalty)
        t = len(joined)
        tokens.append(disc.discretize(joined))
        tokens.append(np.full((seq_len - 1, joined.shape[1]), disc.vocab_size, dtype=np.int64))
        real.append(np.r_[np.ones(t, bool), np.zeros(seq_len - 1, bool)])
        starts.append(row + np.arange(max(t - 1, 0)))
        row += t + seq_len - 1
    if not tokens:
        raise DatasetError("no episodes")
    return Windows(np.concatenate(tokens), np.concatenate(real), np.concatenate(starts).astype(np.int64), seq_len)


def fit_discretizer(
    episodes: list[Episode], vocab_size: int, discount: float = 0.99, penalty: float | None = -100.0, **kw
) -> QuantileDiscretizer:
    """TT's discretizer fitted on every real transition row of the dataset."""
    data = np.concatenate([joined_rows(ep, discount, penalty) for ep in episodes])
    return QuantileDiscretizer.fit(data, vocab_size, **kw)


def split_episodes(n_episodes: int, heldout_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train / held-out episode indices (whole episodes held out: windows overlap within one)."""
    if not 0 < heldout_fraction < 1:
        raise DatasetError(f"held-out fraction must be in (0, 1), got {heldout_fraction}")
    if n_episodes < 2:
        raise DatasetError(f"need at least 2 episodes to hold some out, got {n_episodes}")
    n_held = min(n_episodes - 1, max(1, round(heldout_fraction * n_episodes)))
    perm = np.random.default_rng(seed).permutation(n_episodes)
    return np.sort(perm[n_held:]), np.sort(perm[:n_held])
