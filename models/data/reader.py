"""Read offline-RL datasets into episodes: D4RL HDF5 files and Minari datasets.

Every loader returns a list of episodes, each a dict of numpy arrays with T rows:
  observations [T, K] float32, actions [T, M] float32, rewards [T] float32,
  terminals [T] bool, timeouts [T] bool, and next_observations [T, K] when the source has them
  (Minari always does; D4RL files only sometimes).
`terminals` marks a true environment termination, `timeouts` a truncation (time limit or the
end of the data); at most the last step of an episode carries either flag.

A step that carries both a termination and a truncation (an env that terminates on its
time limit's last step) is a termination: `timeouts` is `truncations & ~terminations`.

D4RL files are one flat table; episodes are split after every step flagged terminal or timeout,
as D4RL's `sequence_dataset` and TT's loader do. Rows after the last flag form a final episode
with no flag set (an incomplete episode; D4RL drops it, TT keeps it): `drop_incomplete` chooses,
and every caller states its choice. Minari stores whole episodes, so the flag does not apply.

This is the project's one dataset reader: data building, training (`tt.dataset`), calibration,
held-out evaluation, `tt.convert` and `data.stalls` all read datasets through this module.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

Episode = dict[str, np.ndarray]


class DatasetError(ValueError):
    """A dataset path or its contents cannot be used (layout, shapes, values)."""


class DatasetFormatError(DatasetError):
    """Raised when a file or directory is not a readable D4RL or Minari dataset."""


def _require(group: h5py.Group, key: str, where: str) -> np.ndarray:
    if key not in group:
        raise DatasetFormatError(f"{where} has no {key!r} array (has {sorted(group.keys())})")
    if not isinstance(group[key], h5py.Dataset):
        raise DatasetFormatError(f"{where}: {key!r} is a group, not an array (dict spaces are not supported)")
    return group[key][()]


def _open(path: Path) -> h5py.File:
    """The HDF5 file at `path`, or DatasetFormatError naming it."""
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise DatasetFormatError(f"{path}: not a readable HDF5 file ({e})") from e


def load_d4rl_hdf5(path: str | Path, drop_incomplete: bool = False) -> list[Episode]:
    """Split a D4RL-layout HDF5 file into episodes."""
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path} does not exist")
    with _open(path) as f:
        obs = _require(f, "observations", str(path))
        act = _require(f, "actions", str(path))
        rew = _require(f, "rewards", str(path))
        term = _require(f, "terminals", str(path))
        # Old D4RL files have no timeouts; their episodes are split at terminals only.
        tout = f["timeouts"][()] if "timeouts" in f else np.zeros(len(rew), bool)
        nxt = f["next_observations"][()] if "next_observations" in f else None
    n = len(rew)
    for name, arr in (("observations", obs), ("actions", act), ("terminals", term), ("timeouts", tout)):
        if len(arr) != n:
            raise DatasetFormatError(f"{path}: {name} has {len(arr)} rows, rewards has {n}")
    if nxt is not None and len(nxt) != n:
        raise DatasetFormatError(f"{path}: next_observations has {len(nxt)} rows, rewards has {n}")
    term, tout = term.astype(bool).reshape(n), tout.astype(bool).reshape(n)
    ends = np.flatnonzero(term | tout)
    bounds = list(zip(np.r_[0, ends[:-1] + 1], ends + 1)) if len(ends) else []
    last = int(ends[-1]) + 1 if len(ends) else 0
    if last < n and not drop_incomplete:
        bounds.append((last, n))
    episodes = []
    for a, b in bounds:
        ep = {
            "observations": obs[a:b].astype(np.float32),
            "actions": act[a:b].astype(np.float32),
            "rewards": rew[a:b].astype(np.float32).reshape(-1),
            "terminals": term[a:b].copy(),
            "timeouts": tout[a:b] & ~term[a:b],
        }
        if nxt is not None:
            ep["next_observations"] = nxt[a:b].astype(np.float32)
        episodes.append(ep)
    return episodes


def minari_data_file(dataset: str | Path) -> Path:
    """Resolve a Minari dataset directory, its data/ folder, its HDF5 file, or a dataset id.

    An id (`pbs/halfcheetah/medium-v0`) is looked up under MINARI_DATASETS_PATH, then
    ~/.minari/datasets, as Minari itself does.
    """
    p = Path(dataset)
    candidates = [p, p / "data" / "main_data.hdf5", p / "main_data.hdf5"]
    if not p.is_absolute() and not p.exists():
        root = Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))
        candidates.append(root / p / "data" / "main_data.hdf5")
    for c in candidates:
        if c.is_file():
            return c
    missing = "" if p.exists() else f": {p} does not exist"
    raise DatasetFormatError(f"no Minari main_data.hdf5 found for {str(dataset)!r}{missing} (tried {candidates})")


def load_minari(dataset: str | Path) -> list[Episode]:
    """Read a Minari dataset (Box observations and actions) into episodes, in episode-id order."""
    path = minari_data_file(dataset)
    episodes = []
    with _open(path) as f:
        names = [k for k in f.keys() if k.startswith("episode_")]
        try:
            names.sort(key=lambda k: int(k[len("episode_"):]))
        except ValueError as e:
            raise DatasetFormatError(f"{path}: unexpected group name in {names[:5]}") from e
        if not names:
            raise DatasetFormatError(f"{path}: no episode_<i> groups (has {sorted(f.keys())[:5]})")
        for name in names:
            episodes.append(_minari_episode(f[name], f"{path}:{name}"))
    return episodes


def _minari_episode(g: h5py.Group, where: str) -> Episode:
    """One Minari episode group: T+1 observations, T actions, rewards, terminations, truncations."""
    obs = _require(g, "observations", where)
    act = _require(g, "actions", where)
    rew = _require(g, "rewards", where).reshape(-1)
    term = _require(g, "terminations", where).astype(bool).reshape(-1)
    trunc = _require(g, "truncations", where).astype(bool).reshape(-1)
    t = len(rew)
    if len(obs) != t + 1 or len(act) != t or len(term) != t or len(trunc) != t:
        raise DatasetFormatError(
            f"{where}: expected T+1 observations and T actions/rewards/terminations/truncations, got "
            f"{len(obs)}, {len(act)}, {t}, {len(term)}, {len(trunc)}"
        )
    return {
        "observations": obs[:-1].astype(np.float32),
        "next_observations": obs[1:].astype(np.float32),
        "actions": act.astype(np.float32),
        "rewards": rew.astype(np.float32),
        "terminals": term,
        "timeouts": trunc & ~term,
    }


def load(dataset: str | Path, *, drop_incomplete: bool) -> list[Episode]:
    """Load either format: an HDF5 file with D4RL's flat keys, else a Minari dataset (its
    directory, data/ folder, main_data.hdf5 or id). `drop_incomplete` applies to D4RL files."""
    p = Path(dataset)
    if p.is_file():
        with _open(p) as f:
            minari = any(k.startswith("episode_") for k in f.keys())
        return load_minari(p) if minari else load_d4rl_hdf5(p, drop_incomplete=drop_incomplete)
    return load_minari(dataset)


def to_flat(episodes: list[Episode]) -> dict[str, np.ndarray]:
    """Concatenate episodes back into D4RL's flat table (for tools that want one array each)."""
    keys = ["observations", "actions", "rewards", "terminals", "timeouts"]
    if episodes and all("next_observations" in e for e in episodes):
        keys.append("next_observations")
    return {k: np.concatenate([e[k] for e in episodes]) for k in keys}
