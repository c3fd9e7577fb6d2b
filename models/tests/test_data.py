"""Dataset generation and reading: SAC trainer resume, numpy actor, Minari output, D4RL reader."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data import build_dataset as bd  # noqa: E402
from data import reader  # noqa: E402
from data.actor import ActorFileError, NumpyActor, random_init_weights  # noqa: E402
from data.envs import UnknownEnvError, family, normalized_score  # noqa: E402


def build_args(**kw) -> argparse.Namespace:
    base = dict(
        env="Hopper-v5", kind="medium", run=None, policy=None, transitions=None, seed=None,
        deterministic=False, minari_root=None, dataset_id=None, policy_dir=None,
        skip_existing=False,
    )
    base.update(kw)
    return argparse.Namespace(**base)


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """A tiny SAC run, stopped at 150 steps and resumed to 300 (no meaningful learning)."""
    from data import train_sac

    out = tmp_path_factory.mktemp("sac") / "Hopper-v5"
    common = ["--env", "Hopper-v5", "--out", str(out), "--ckpt-every", "150",
              "--learning-starts", "100", "--eval-episodes", "1", "--seed", "3"]
    train_sac.main(["--steps", "150", *common])
    first = json.loads((out / "manifest.json").read_text())
    train_sac.main(["--steps", "300", *common])
    return out, first


def test_sac_resume_continues_from_checkpoint(sac_run):
    # Compared against: the first run's own manifest and the step budget.
    out, first = sac_run
    m = json.loads((out / "manifest.json").read_text())
    assert first["checkpoint_step"] == 150 and first["target_steps"] == 150
    assert [s["step"] for s in m["snapshots"]] == [150, 300]
    assert m["snapshots"][0]["sha256"] == first["snapshots"][0]["sha256"]
    assert m["finished"] and m["checkpoint_step"] == 300
    with np.load(out / "ckpt" / "replay.npz") as z:
        assert z["observations"].shape[0] == 300
    for s in m["snapshots"]:
        assert bd.sha256_file(out / s["file"]) == s["sha256"]


def test_checkpoint_round_trip_restores_actor(sac_run):
    # Compared against: the actor snapshot written at the same step, before the restore.
    from data import train_sac

    out, _ = sac_run
    model = train_sac.make_model("Hopper-v5", 0, 300, 100)
    state = train_sac.load_checkpoint(model, out / "ckpt")
    assert state["num_timesteps"] == model.num_timesteps == 300
    restored = train_sac.actor_weights(model)
    with np.load(out / "snapshots" / "actor_0000300.npz") as z:
        for k in z.files:
            np.testing.assert_array_equal(restored[k], z[k])


def test_numpy_actor_matches_sbx_policy(sac_run):
    # Compared against: sbx's own JAX actor (deterministic action, Gaussian mean and std).
    from data import train_sac

    out, _ = sac_run
    model = train_sac.make_model("Hopper-v5", 0, 300, 100)
    train_sac.load_checkpoint(model, out / "ckpt")
    actor = NumpyActor.load(out / "snapshots" / "actor_0000300.npz")
    obs = np.random.default_rng(0).standard_normal((8, 11)).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(actor.act(obs), want, atol=1e-5)
    dist = model.policy.actor_state.apply_fn(model.policy.actor_state.params, obs)
    mean, std = actor.distribution(obs)
    np.testing.assert_allclose(mean, np.asarray(dist.distribution.mean()), atol=1e-5)
    np.testing.assert_allclose(std, np.asarray(dist.distribution.stddev()), rtol=1e-4)


def test_medium_replay_split_matches_monitor_episodes(sac_run):
    # Compared against: SB3's Monitor wrapper, which recorded each training episode's length
    # and return independently of the replay buffer.
    out, _ = sac_run
    m = json.loads((out / "manifest.json").read_text())
    eps = bd.replay_episodes(out, 300, m["resume_cuts"])
    assert sum(len(e.rewards) for e in eps) == 300
    with np.load(out / "ckpt" / "replay.npz") as z:
        np.testing.assert_array_equal(
            np.concatenate([e.observations[:-1] for e in eps]), z["observations"][:, 0]
        )
    whole = [e for e in eps if e.terminations[-1] or (e.truncations[-1] and len(e.rewards) == 1000)]
    assert len(whole) == len(m["episodes"])
    for e, logged in zip(whole, m["episodes"]):
        assert len(e.rewards) == logged["length"]
        assert e.rewards.sum() == pytest.approx(logged["return"], rel=1e-4, abs=1e-3)
    for e in eps:
        assert not (e.terminations[:-1] | e.truncations[:-1]).any()
        assert e.terminations[-1] != e.truncations[-1]


def test_generator_writes_minari_that_minari_reads(tmp_path):
    # Compared against: Minari's own loader, and Gymnasium replaying the stored actions.
    import minari

    policy = tmp_path / "rand.npz"
    np.savez(policy, **random_init_weights(11, 3, seed=0))
    root = tmp_path / "minari"
    man = bd.build(build_args(policy=str(policy), transitions=300, minari_root=str(root),
                              policy_dir=str(tmp_path / "policies")))
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    ds = minari.load_dataset("pbs/hopper/medium-v0")
    assert ds.total_steps == man["transitions"] == 300
    assert ds.total_episodes == man["episodes"]
    assert ds.spec.env_spec.id == "Hopper-v5"
    assert minari.get_normalized_score(ds, np.array([3234.3]))[0] == pytest.approx(1.0)
    mine = reader.load_minari("pbs/hopper/medium-v0")
    episodes = list(ds.iterate_episodes())
    for e, r in zip(episodes, mine):
        np.testing.assert_allclose(e.observations[:-1], r["observations"], rtol=1e-6)
        np.testing.assert_allclose(e.rewards, r["rewards"], rtol=1e-6)
    assert episodes[-1].truncations[-1]
    assert sum(len(e.rewards) for e in episodes) == 300
    # Replaying the first episode's actions from its seed reproduces its observations.
    env = gym.make("Hopper-v5")
    with h5py.File(reader.minari_data_file("pbs/hopper/medium-v0")) as f:
        seed = int(f["episode_0"].attrs["seed"])
    assert seed == man["seed"]
    obs, _ = env.reset(seed=seed)
    np.testing.assert_allclose(obs, episodes[0].observations[0])
    for t, a in enumerate(episodes[0].actions):
        obs, rew, term, trunc, _ = env.step(a)
        np.testing.assert_allclose(obs, episodes[0].observations[t + 1], rtol=1e-5, atol=1e-6)
        assert rew == pytest.approx(episodes[0].rewards[t])
    assert term == bool(episodes[0].terminations[-1])
    # Return statistics in the manifest agree with the data.
    rets = [float(e.rewards.sum()) for e in episodes]
    assert man["returns"]["all_episodes"]["mean"] == pytest.approx(np.mean(rets))
    assert json.loads((tmp_path / "policies" / "hopper" / "medium.dataset.json").read_text()) == man
    # Building again refuses to overwrite, unless told to skip.
    with pytest.raises(bd.BuildError, match="already exists"):
        bd.build(build_args(policy=str(policy), transitions=300, minari_root=str(root)))
    assert bd.build(build_args(policy=str(policy), minari_root=str(root), skip_existing=True)) == man


def test_medium_expert_concatenates_parts(tmp_path):
    # Compared against: the two part datasets as Minari reads them.
    import minari

    policy = tmp_path / "rand.npz"
    np.savez(policy, **random_init_weights(11, 3, seed=1))
    root = tmp_path / "minari"
    for kind, n in (("medium", 120), ("expert", 80)):
        bd.build(build_args(kind=kind, policy=str(policy), transitions=n, minari_root=str(root)))
    man = bd.build(build_args(kind="medium-expert", minari_root=str(root)))
    assert man["transitions"] == 200
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    both = minari.load_dataset("pbs/hopper/medium-expert-v0")
    parts = [minari.load_dataset(f"pbs/hopper/{k}-v0") for k in ("medium", "expert")]
    assert both.total_episodes == sum(p.total_episodes for p in parts)
    got = np.concatenate([e.actions for e in both.iterate_episodes()])
    want = np.concatenate([e.actions for p in parts for e in p.iterate_episodes()])
    np.testing.assert_array_equal(got, want)


def test_medium_choice_and_errors():
    # Compared against: the documented selection rule (first snapshot at the target level).
    snaps = [{"step": s, "normalized_stochastic": v} for s, v in ((10, 5.0), (20, 41.0), (30, 60.0))]
    assert bd.choose_medium("HalfCheetah-v5", {"snapshots": snaps})["step"] == 20
    with pytest.raises(bd.BuildError, match="best so far 60.0 at step 30"):
        bd.choose_medium("Walker2d-v5", {"snapshots": snaps})
    with pytest.raises(bd.BuildError, match="not finished"):
        bd.choose_expert("Hopper-v5", {"snapshots": snaps, "finished": False})
    with pytest.raises(UnknownEnvError, match="Ant-v5"):
        family("Ant-v5")
    with pytest.raises(bd.BuildError, match="drop --transitions"):
        bd.build(build_args(kind="medium-replay", transitions=5, minari_root="/nonexistent"))


def test_normalized_score_uses_d4rl_constants():
    # Compared against: D4RL's infos.py reference scores.
    assert normalized_score("HalfCheetah-v5", -280.178953) == pytest.approx(0.0)
    assert normalized_score("Hopper-v5", 3234.3) == pytest.approx(100.0)
    assert normalized_score("Walker2d-v5", (1.629008 + 4592.3) / 2) == pytest.approx(50.0)


def test_actor_file_errors(tmp_path):
    with pytest.raises(ActorFileError, match="does not exist"):
        NumpyActor.load(tmp_path / "missing.npz")
    w = random_init_weights(4, 2, seed=0)
    del w["W_mean"]
    np.savez(tmp_path / "bad.npz", **w)
    with pytest.raises(ActorFileError, match="W_mean"):
        NumpyActor.load(tmp_path / "bad.npz")


def write_d4rl(path: Path, with_timeouts: bool = True, with_next: bool = True) -> dict:
    """A D4RL-layout file: episodes end at a terminal (row 4), a timeout (row 9), and 3
    unflagged trailing rows."""
    n = 13
    rng = np.random.default_rng(0)
    data = {
        "observations": rng.standard_normal((n, 3)).astype(np.float32),
        "actions": rng.standard_normal((n, 2)).astype(np.float32),
        "rewards": rng.standard_normal(n).astype(np.float32),
        "terminals": np.zeros(n, bool),
    }
    data["terminals"][4] = True
    if with_timeouts:
        data["timeouts"] = np.zeros(n, bool)
        data["timeouts"][9] = True
    if with_next:
        data["next_observations"] = rng.standard_normal((n, 3)).astype(np.float32)
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f.create_dataset(k, data=v)
        f.create_group("infos").create_dataset("qpos", data=np.zeros((n, 2)))
    return data


def test_reader_splits_d4rl_file(tmp_path):
    # Compared against: D4RL's split rule (end after terminals | timeouts) on known flags.
    data = write_d4rl(tmp_path / "d.hdf5")
    eps = reader.load(tmp_path / "d.hdf5", drop_incomplete=False)
    assert [len(e["rewards"]) for e in eps] == [5, 5, 3]
    assert eps[0]["terminals"][-1] and not eps[0]["timeouts"].any()
    assert eps[1]["timeouts"][-1] and not eps[1]["terminals"].any()
    assert not (eps[2]["terminals"].any() or eps[2]["timeouts"].any())
    np.testing.assert_array_equal(eps[1]["observations"], data["observations"][5:10])
    np.testing.assert_array_equal(eps[2]["next_observations"], data["next_observations"][10:])
    assert eps[0]["observations"].shape == (5, 3) and eps[0]["actions"].shape == (5, 2)
    flat = reader.to_flat(eps)
    for k in ("observations", "actions", "rewards", "terminals", "next_observations"):
        np.testing.assert_array_equal(flat[k], data[k])
    assert len(reader.load_d4rl_hdf5(tmp_path / "d.hdf5", drop_incomplete=True)) == 2


def test_reader_d4rl_without_timeouts_and_bad_files(tmp_path):
    write_d4rl(tmp_path / "old.hdf5", with_timeouts=False, with_next=False)
    eps = reader.load_d4rl_hdf5(tmp_path / "old.hdf5")
    assert [len(e["rewards"]) for e in eps] == [5, 8]
    assert "next_observations" not in eps[0]
    with h5py.File(tmp_path / "bad.hdf5", "w") as f:
        f.create_dataset("observations", data=np.zeros((3, 2)))
    with pytest.raises(reader.DatasetFormatError, match="'actions'"):
        reader.load_d4rl_hdf5(tmp_path / "bad.hdf5")
    with pytest.raises(reader.DatasetFormatError, match="no Minari"):
        reader.load(tmp_path / "nowhere", drop_incomplete=False)


def test_rollback_manifest_after_a_kill():
    # Compared against: a hand-written manifest of a run killed after step 25 with its last
    # checkpoint at 20 (entries past 20 must go; the open episode at 20 becomes a cut).
    from data.train_sac import rollback_manifest

    m = {
        "episodes": [{"end_step": 12}, {"end_step": 20}, {"end_step": 24}],
        "snapshots": [{"step": 10}, {"step": 20}, {"step": 30}],
        "resume_cuts": [5, 20, 28],
    }
    rollback_manifest(m, 20, episode_open=False)
    assert m == {
        "episodes": [{"end_step": 12}, {"end_step": 20}],
        "snapshots": [{"step": 10}, {"step": 20}],
        "resume_cuts": [5],
    }
    rollback_manifest(m, 20, episode_open=True)
    assert m["resume_cuts"] == [5, 20]
    rollback_manifest(m, 20, episode_open=True)
    assert m["resume_cuts"] == [5, 20]
