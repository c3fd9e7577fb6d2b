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
    weighted, masked cross-entropy averaged over every position) that tt.train records: a
    consistency check against the training objective, not an independent reference."""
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


def test_behaviour_action_ce_matches_the_actors_own_samples():
    """The analytic bin probabilities of the squashed Gaussian against the frequencies of
    actions the actor samples itself (NumpyActor.act), and CE on its own samples ~ its entropy."""
    from data.actor import NumpyActor, random_init_weights
    from tt.discretizer import QuantileDiscretizer
    from tt.heldout import behaviour_action_ce

    actor = NumpyActor(random_init_weights(3, 2, seed=4, hidden=(16,)))
    rng = np.random.default_rng(0)
    obs = np.tile(rng.normal(size=(1, 3)), (20000, 1))  # one state: frequencies estimate P(bin)
    act = actor.act(obs, rng)
    rows = np.concatenate([obs, act, np.zeros((len(obs), 2))], axis=1)
    edges = np.quantile(rows, np.linspace(0, 1, 11), axis=0)  # V = 10, strictly increasing in act
    edges[:, :3] = np.linspace(-5, 5, 11)[:, None]
    disc = QuantileDiscretizer(edges)
    ep = {"observations": obs, "actions": act}
    got = behaviour_action_ce(actor, [ep], disc, obs_dim=3)
    assert got["tokens"] == 2 * len(obs)
    assert got["cross_entropy"] == pytest.approx(got["entropy"], abs=0.02)
    # the entropy of the empirical bin frequencies (quantile bins: ~uniform) agrees
    tokens = disc.discretize(act, [3, 4])
    freq = np.stack([np.bincount(tokens[:, j], minlength=10) / len(tokens) for j in range(2)])
    empirical = float(-(freq * np.log(freq)).sum(1).mean())
    assert got["entropy"] == pytest.approx(empirical, abs=0.02)
