"""TT's quantile discretizer: V bins per dimension from order statistics of the dataset.

The edge rule is TT's current one: with p = ceil(n / V), the sorted column's rows 0, p, 2p, ...
followed by the column maximum. That yields V+1 edges only when ceil(n / p) == V; other sizes
are rejected here rather than indexed past (TT would silently misbehave).
"""

from __future__ import annotations

import math

import numpy as np


class DiscretizerError(ValueError):
    """The data cannot be discretized into the requested bins (too few rows, bad values)."""


class ZeroWidthValueBin(DiscretizerError):
    """A value-column bin has zero width: TT's 'rebin for sparse reward tasks' condition."""


def quantile_edges(data: np.ndarray, vocab_size: int) -> np.ndarray:
    """Edges [V+1, D] of TT's rule, or DiscretizerError when the rule gives another count."""
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[0] == 0:
        raise DiscretizerError(f"data must be a non-empty [n, D] array, got shape {list(data.shape)}")
    if vocab_size < 1:
        raise DiscretizerError(f"vocab_size must be >= 1, got {vocab_size}")
    if not np.all(np.isfinite(data)):
        bad = sorted(set(np.nonzero(~np.isfinite(data))[1].tolist()))
        raise DiscretizerError(f"data has non-finite entries in columns {bad}")
    n = data.shape[0]
    per_bin = math.ceil(n / vocab_size)
    edges = np.concatenate([np.sort(data, axis=0)[::per_bin], data.max(axis=0, keepdims=True)])
    if edges.shape[0] != vocab_size + 1:
        raise DiscretizerError(
            f"{n} rows give {edges.shape[0]} quantile edges for V={vocab_size} "
            f"(p = ceil(n/V) = {per_bin}); TT's rule needs ceil(n/p) == V: use more data or fewer bins"
        )
    return edges


class QuantileDiscretizer:
    """Per-dimension bins; `edges` is [V+1, D] (TT's `thresholds`; model.json stores its transpose)."""

    def __init__(self, edges: np.ndarray):
        edges = np.asarray(edges, dtype=np.float64)
        if edges.ndim != 2 or edges.shape[0] < 2:
            raise DiscretizerError(f"edges must be [V+1, D] with V >= 1, got shape {list(edges.shape)}")
        if not np.all(np.isfinite(edges)) or np.any(np.diff(edges, axis=0) < 0):
            raise DiscretizerError("edges must be finite and non-decreasing per dimension")
        self.edges = edges
        self.vocab_size = edges.shape[0] - 1

    @classmethod
    def fit(cls, data: np.ndarray, vocab_size: int, check_value_bins: bool = True) -> "QuantileDiscretizer":
        """Fit on the joined [obs, act, r, R] rows.

        check_value_bins raises ZeroWidthValueBin when the last (value) column has a bin of
        zero width, TT's sparse-reward condition (TT's current code has that check disabled;
        pass False to reproduce it exactly).
        """
        disc = cls(quantile_edges(data, vocab_size))
        if check_value_bins:
            disc.check_value_bins()
        return disc

    def check_value_bins(self) -> None:
        widths = np.diff(self.edges[:, -1])
        if np.any(widths == 0):
            raise ZeroWidthValueBin(
                f"value column has {int((widths == 0).sum())} zero-width bins: rebin for sparse reward tasks "
                "(more data or fewer bins; tt.train --allow-zero-width-value-bins accepts them)"
            )

    @property
    def dim(self) -> int:
        return self.edges.shape[1]

    def _cols(self, x: np.ndarray, dims) -> np.ndarray:
        edges = self.edges if dims is None else self.edges[:, dims]
        if x.shape[-1] != edges.shape[1]:
            raise DiscretizerError(f"last axis has {x.shape[-1]} entries, expected {edges.shape[1]}")
        return edges

    def discretize(self, x: np.ndarray, dims=None) -> np.ndarray:
        """Largest i with x >= edge_i (0 below the first edge), clipped to [0, V-1]."""
        x = np.asarray(x, dtype=np.float64)
        edges = self._cols(x, dims)
        if not np.all(np.isfinite(x)):
            raise DiscretizerError("cannot discretize non-finite values")
        # edges are sorted, so #(edges <= x) - 1 is the largest i with x >= edge_i
        flat = x.reshape(-1, edges.shape[1])
        count = np.stack([np.searchsorted(edges[:, d], flat[:, d], side="right") for d in range(flat.shape[1])], -1)
        return np.clip(count - 1, 0, self.vocab_size - 1).astype(np.int64).reshape(x.shape)

    def midpoints(self, dims=None) -> np.ndarray:
        """[V, D'] bin midpoints: what a token reconstructs to."""
        edges = self.edges if dims is None else self.edges[:, dims]
        return (edges[:-1] + edges[1:]) / 2.0

    def reconstruct(self, indices: np.ndarray, dims=None) -> np.ndarray:
        """Midpoint of edges i and i+1 (indices clipped to [0, V-1] as TT does)."""
        indices = np.clip(np.asarray(indices, dtype=np.int64), 0, self.vocab_size - 1)
        mids = self.midpoints(dims)
        if indices.shape[-1] != mids.shape[1]:
            raise DiscretizerError(f"last axis has {indices.shape[-1]} entries, expected {mids.shape[1]}")
        return np.take_along_axis(mids, indices.reshape(-1, mids.shape[1]), axis=0).reshape(indices.shape)

    def expectation(self, probs: np.ndarray, dim: int) -> np.ndarray:
        """sum_i p_i * midpoint_i over a softmax with V or V+1 columns; the stop column is dropped
        without renormalising (TT's `value_expectation`)."""
        probs = np.asarray(probs, dtype=np.float64)
        v = self.vocab_size
        if probs.shape[-1] == v + 1:
            probs = probs[..., :v]
        elif probs.shape[-1] != v:
            raise DiscretizerError(f"probabilities have {probs.shape[-1]} columns, expected {v} or {v + 1}")
        return probs @ self.midpoints([dim])[:, 0]
