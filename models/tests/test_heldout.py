"""Per-group held-out quality (tt.heldout) against the training objective it decomposes."""

from pathlib import Path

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


def test_behaviour_specs_assign_each_episode_its_policy():
    """A medium-expert split: episodes 0-199 from the medium actor, 200+ from the expert one."""
    from tt.heldout import parse_behaviour, policy_of_episodes

    pol = parse_behaviour(["e.npz@200", "m.npz@0"])
    assert [str(p) for p, _ in pol] == ["m.npz", "e.npz"]
    assert policy_of_episodes(pol, [0, 5, 199, 200, 399]) == [0, 0, 0, 1, 1]
    assert parse_behaviour(["only.npz"]) == [(Path("only.npz"), 0)]
    for bad in (["a.npz@1"], ["a.npz@0", "b.npz@0"], ["a.npz@x"], ["a.npz@-3"]):
        with pytest.raises(ValueError, match="--behaviour-policy"):
            parse_behaviour(bad)


def test_mixed_floor_pools_the_policies_by_tokens():
    """Two actors on their own episodes: the pooled CE is the token-weighted mean of each
    actor's own behaviour_action_ce (and one actor alone reduces to it)."""
    from data.actor import NumpyActor, random_init_weights
    from tt.discretizer import QuantileDiscretizer
    from tt.heldout import behaviour_action_ce, mixed_behaviour_action_ce

    actors = [NumpyActor(random_init_weights(3, 2, seed=s, hidden=(8,))) for s in (1, 2)]
    rng = np.random.default_rng(0)
    eps = []
    for n, actor in zip((300, 100), actors):
        obs = rng.normal(size=(n, 3))
        eps.append({"observations": obs, "actions": actor.act(obs, rng)})
    edges = np.linspace(-1, 1, 11)[:, None].repeat(7, 1)
    edges[:, :3] = np.linspace(-5, 5, 11)[:, None]
    disc = QuantileDiscretizer(edges)
    a = behaviour_action_ce(actors[0], [eps[0]], disc, obs_dim=3)
    b = behaviour_action_ce(actors[1], [eps[1]], disc, obs_dim=3)
    got = mixed_behaviour_action_ce(actors, [0, 1], eps, disc, obs_dim=3)
    assert got["tokens"] == a["tokens"] + b["tokens"] == 800
    assert got["cross_entropy"] == pytest.approx((3 * a["cross_entropy"] + b["cross_entropy"]) / 4)
    assert mixed_behaviour_action_ce(actors, [0], eps[:1], disc, obs_dim=3) == pytest.approx(a)
