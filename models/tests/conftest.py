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
