"""A numpy re-implementation of sbx's SAC actor (squashed Gaussian MLP).

Datasets are rolled out with this actor rather than with JAX so that generation is fast,
single-threaded and needs only the small `.npz` snapshot that is committed to the repository.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# sbx's SquashedGaussianActor clips log-std to this range.
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class ActorFileError(ValueError):
    """Raised when an actor snapshot file is missing arrays or has inconsistent shapes."""


class NumpyActor:
    """MLP with ReLU hidden layers, a mean head and a log-std head, tanh-squashed."""

    def __init__(self, weights: dict[str, np.ndarray]):
        try:
            n_hidden = int(weights["n_hidden"])
            self.hidden = [
                (weights[f"W{i}"].astype(np.float64), weights[f"b{i}"].astype(np.float64))
                for i in range(n_hidden)
            ]
            self.w_mean = weights["W_mean"].astype(np.float64)
            self.b_mean = weights["b_mean"].astype(np.float64)
            self.w_logstd = weights["W_logstd"].astype(np.float64)
            self.b_logstd = weights["b_logstd"].astype(np.float64)
            self.low = weights["action_low"].astype(np.float64)
            self.high = weights["action_high"].astype(np.float64)
        except KeyError as e:
            raise ActorFileError(f"actor snapshot lacks array {e.args[0]!r}") from e
        dims = [w.shape for w, _ in self.hidden] + [self.w_mean.shape]
        for (a, b), (c, _) in zip(dims, dims[1:]):
            if b != c:
                raise ActorFileError(f"actor layer shapes do not chain: {dims}")
        if self.w_mean.shape != self.w_logstd.shape:
            raise ActorFileError("mean and log-std heads differ in shape")
        self.obs_dim = dims[0][0]
        self.act_dim = self.w_mean.shape[1]

    @classmethod
    def load(cls, path: str | Path) -> "NumpyActor":
        """Load a snapshot written by `data.train_sac` (or `random_init_weights`)."""
        path = Path(path)
        if not path.is_file():
            raise ActorFileError(f"actor snapshot {path} does not exist")
        with np.load(path) as z:
            return cls({k: z[k] for k in z.files})

    def distribution(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pre-squash Gaussian mean and std for a batch (or one) observation."""
        x = np.asarray(obs, dtype=np.float64)
        for w, b in self.hidden:
            x = np.maximum(x @ w + b, 0.0)
        mean = x @ self.w_mean + self.b_mean
        log_std = np.clip(x @ self.w_logstd + self.b_logstd, LOG_STD_MIN, LOG_STD_MAX)
        return mean, np.exp(log_std)

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Action in the env's bounds; deterministic (tanh of the mean) when `rng` is None."""
        mean, std = self.distribution(obs)
        pre = mean if rng is None else mean + std * rng.standard_normal(mean.shape)
        squashed = np.tanh(pre)
        return self.low + 0.5 * (squashed + 1.0) * (self.high - self.low)


def random_init_weights(
    obs_dim: int, act_dim: int, seed: int, hidden: tuple[int, ...] = (256, 256)
) -> dict[str, np.ndarray]:
    """Weights of an untrained actor (for tests and for a random-policy baseline)."""
    rng = np.random.default_rng(seed)
    sizes = (obs_dim, *hidden)
    out: dict[str, np.ndarray] = {"n_hidden": np.array(len(hidden))}
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        out[f"W{i}"] = (rng.standard_normal((a, b)) / np.sqrt(a)).astype(np.float32)
        out[f"b{i}"] = np.zeros(b, np.float32)
    for head in ("mean", "logstd"):
        out[f"W_{head}"] = (rng.standard_normal((sizes[-1], act_dim)) * 0.01).astype(np.float32)
        out[f"b_{head}"] = np.zeros(act_dim, np.float32)
    out["action_low"] = -np.ones(act_dim, np.float32)
    out["action_high"] = np.ones(act_dim, np.float32)
    return out
