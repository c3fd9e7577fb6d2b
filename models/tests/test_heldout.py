"""Per-group held-out quality (tt.heldout) against the training objective it decomposes."""

import numpy as np
import pytest

from tt.heldout import GROUPS, group_of_target, heldout_quality
from tt.train import heldout_loss


def test_groups_follow_the_predicted_dimension(trained):
    trainer, _, _ = trained
    model = trainer.model
    c = model.cfg
    d = model.transition_dim
    g = group_of_target(model, 2 * d)
    # position i predicts dimension (i + 1) mod D: the last obs dim is predicted at K - 2
    assert list(g[: d]) == [0] * (c.observation_dim - 1) + [1] * c.action_dim + [2, 3, 0]
    assert list(g[d:]) == list(g[:d])


def test_weighted_groups_reproduce_the_heldout_loss(trained):
    """sum_g weight_g * CE_g * tokens_g over all window positions is the training loss (TT's
    weighted, masked cross-entropy averaged over every position) that tt.train records."""
    trainer, _, _ = trained
    model, windows = trainer.model.eval(), trainer.held_w
    table = heldout_quality(model, windows)
    assert set(table) == set(GROUPS)
    c = model.cfg
    weight = {"observation": 1.0, "action": c.action_weight, "reward": c.reward_weight, "value": c.value_weight}
    x, _, _ = windows.batch(np.arange(1))
    positions = len(windows) * x.shape[1]
    total = sum(weight[g] * r["cross_entropy"] * r["tokens"] for g, r in table.items()) / positions
    which = np.arange(len(windows))
    assert total == pytest.approx(heldout_loss(model, windows, which, 8, "cpu"), rel=1e-5)
    for r in table.values():
        assert 0.0 <= r["top1"] <= 1.0 and r["bin_error"] >= 0.0
