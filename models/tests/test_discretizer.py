"""The quantile discretizer against an independent, loop-based re-implementation of TT's rule
(edges = sorted rows 0, p, 2p, ... then the max; discretize = largest i with x >= edge_i,
clipped; reconstruct = midpoint; expectation drops the stop column without renormalising)."""

import math

import numpy as np
import pytest

from tt.discretizer import DiscretizerError, QuantileDiscretizer, ZeroWidthValueBin, quantile_edges


def tt_edges(column, v):
    s = sorted(column.tolist())
    p = math.ceil(len(s) / v)
    return [s[i] for i in range(0, len(s), p)] + [max(s)]


def tt_discretize(x, edges, v):
    best = -1
    for i, e in enumerate(edges):
        if x >= e:
            best = i
    return min(max(best, 0), v - 1)


@pytest.mark.parametrize("n,v", [(1000, 100), (2000, 100), (257, 16), (10, 10)])
def test_edges_and_round_trip_match_tt_rule(n, v):
    rng = np.random.default_rng(n)
    data = np.column_stack([rng.standard_normal(n), rng.exponential(size=n), rng.integers(0, 5, n)])
    disc = QuantileDiscretizer.fit(data, v, check_value_bins=False)
    for d in range(data.shape[1]):
        assert disc.edges[:, d].tolist() == tt_edges(data[:, d], v)
    probe = np.concatenate([data[:50], data[:50] + 0.013, data.min(0, keepdims=True) - 1, data.max(0, keepdims=True) + 1])
    idx = disc.discretize(probe)
    for row, irow in zip(probe, idx):
        for d in range(data.shape[1]):
            assert irow[d] == tt_discretize(row[d], disc.edges[:, d].tolist(), v)
    recon = disc.reconstruct(idx)
    expect = (disc.edges[idx, np.arange(3)] + disc.edges[idx + 1, np.arange(3)]) / 2
    np.testing.assert_array_equal(recon, expect)
    # TT's own self-test: data rows reconstruct within the widest bin and re-discretize to themselves
    i0 = disc.discretize(data)
    r0 = disc.reconstruct(i0)
    assert np.all(np.abs(data - r0) <= np.diff(disc.edges, axis=0).max(0))
    assert np.array_equal(disc.discretize(r0), i0) or np.any(np.diff(disc.edges, axis=0) == 0)


def test_too_few_edges_is_an_error():
    # n = 1050, V = 100: p = 11 and the rule yields 97 edges, not 101
    data = np.random.default_rng(0).standard_normal((1050, 2))
    assert len(tt_edges(data[:, 0], 100)) == 97
    with pytest.raises(DiscretizerError, match="97 quantile edges"):
        quantile_edges(data, 100)
    with pytest.raises(DiscretizerError):
        quantile_edges(data[:50], 100)  # fewer rows than bins


def test_duplicate_edges_give_no_nan():
    data = np.zeros((400, 2))
    data[:300, 0] = 1.0  # many equal values: duplicate edges
    data[:, 1] = np.arange(400)
    disc = QuantileDiscretizer.fit(data, 40)
    assert np.any(np.diff(disc.edges[:, 0]) == 0)
    idx = disc.discretize(data)
    assert idx.min() >= 0 and idx.max() <= 39
    for x, i in zip(data[:, 0], idx[:, 0]):
        assert i == tt_discretize(x, disc.edges[:, 0].tolist(), 40)
    recon = disc.reconstruct(idx)
    assert np.all(np.isfinite(recon))
    probs = np.full((3, 41), 1 / 41)
    assert np.all(np.isfinite(disc.expectation(probs, 0)))


def test_zero_width_value_bin_is_tt_error():
    data = np.random.default_rng(1).standard_normal((400, 3))
    data[:200, -1] = 0.0  # sparse value column
    with pytest.raises(ZeroWidthValueBin, match="rebin for sparse reward tasks"):
        QuantileDiscretizer.fit(data, 40)
    QuantileDiscretizer.fit(data, 40, check_value_bins=False)  # TT's current behaviour


def test_expectation_drops_stop_without_renormalising():
    data = np.random.default_rng(2).standard_normal((100, 2))
    disc = QuantileDiscretizer.fit(data, 10)
    probs = np.random.default_rng(3).dirichlet(np.ones(11), size=4)
    mids = [(disc.edges[i, 1] + disc.edges[i + 1, 1]) / 2 for i in range(10)]
    expect = [sum(p[i] * mids[i] for i in range(10)) for p in probs]
    np.testing.assert_allclose(disc.expectation(probs, 1), expect, rtol=1e-12)
    with pytest.raises(DiscretizerError):
        disc.expectation(probs[:, :5], 1)


def test_bad_inputs_are_typed_errors():
    with pytest.raises(DiscretizerError, match="non-finite"):
        quantile_edges(np.array([[np.nan], [1.0]]), 1)
    disc = QuantileDiscretizer.fit(np.random.default_rng(0).standard_normal((100, 2)), 10)
    with pytest.raises(DiscretizerError, match="expected 2"):
        disc.discretize(np.zeros((3, 5)))
    with pytest.raises(DiscretizerError):
        QuantileDiscretizer(np.array([[1.0], [0.0]]))
