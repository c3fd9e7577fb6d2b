"""The replay check against Gymnasium itself: a record made by stepping Gymnasium passes, and a
changed reward, length, ending or return is reported with its run and step."""

import json

import gymnasium as gym
import numpy as np
import pytest

from replay.verify import verify


def make_record(run_id="r0", steps=12, env_id="Hopper-v5", limit=1000, seed=3):
    """An episode played in Gymnasium from a seeded reset, as a record holds it."""
    env = gym.make(env_id, max_episode_steps=limit, disable_env_checker=True)
    env.reset(seed=seed)
    qpos, qvel = env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()
    rng = np.random.default_rng(seed)
    actions, rewards, outcome = [], [], "time_limit"
    for _ in range(steps):
        a = rng.uniform(-0.3, 0.3, env.action_space.shape)
        _, r, term, trunc, _ = env.step(a)
        actions.append(a.tolist())
        rewards.append(float(r))
        if term or trunc:
            outcome = "terminated" if term else "time_limit"
            break
    total = 0.0
    for r in rewards:
        total += r
    return {
        "run_id": run_id, "env": env_id, "episode_length": limit, "length": len(actions),
        "outcome": outcome, "raw_return": total, "series": {"reward": rewards},
        "replay": {"qpos": qpos.tolist(), "qvel": qvel.tolist(), "actions": actions},
    }


def write(tmp_path, *recs):
    (tmp_path / "records").mkdir(exist_ok=True)
    with open(tmp_path / "records" / "a.jsonl", "w") as f:
        for r in recs:
            f.write(json.dumps(r) + "\n")
    return tmp_path


def test_a_gymnasium_episode_verifies(tmp_path):
    out = verify([write(tmp_path, make_record(), make_record("r1", env_id="HalfCheetah-v5"))])
    assert out.verified == ["r0", "r1"] and not out.mismatches


def test_a_changed_reward_names_the_run_and_step(tmp_path):
    rec = make_record()
    rec["series"]["reward"][5] += 1e-12
    out = verify([write(tmp_path, rec)])
    assert len(out.mismatches) == 1
    assert "run r0" in out.mismatches[0] and "step 5: reward" in out.mismatches[0]


def test_a_changed_return_length_or_ending_is_a_mismatch(tmp_path):
    for change in ("raw_return", "length", "outcome"):
        rec = make_record()
        rec[change] = {"raw_return": rec["raw_return"] + 1e-9, "length": rec["length"] + 1,
                       "outcome": "terminated"}[change]
        out = verify([write(tmp_path, rec)])
        assert len(out.mismatches) == 1, change


def test_a_time_limit_is_replayed_as_one(tmp_path):
    rec = make_record(env_id="HalfCheetah-v5", limit=8, steps=20)
    assert rec["length"] == 8 and rec["outcome"] == "time_limit"
    assert verify([write(tmp_path, rec)]).verified == ["r0"]


def test_a_termination_is_replayed_as_one(tmp_path):
    rec = make_record(steps=500, seed=1)
    assert rec["outcome"] == "terminated" and rec["length"] < 500
    assert verify([write(tmp_path, rec)]).verified == ["r0"]


def test_records_without_actions_are_unverifiable_not_failures(tmp_path):
    old = make_record("old")
    del old["replay"]
    out = verify([write(tmp_path, old, make_record())])
    assert out.unverifiable == ["old"] and out.verified == ["r0"] and not out.mismatches


def test_an_empty_directory_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        verify([tmp_path])


def test_render_draws_the_replayed_episode(tmp_path):
    """The GIF has a frame per `every` steps plus the start, and the body moves between them."""
    from PIL import Image

    from replay.render import frames, write_gif

    rec = make_record(env_id="HalfCheetah-v5", steps=12)
    images = frames(rec, every=4, size=64)
    assert len(images) == 1 + 12 // 4
    assert images[0].shape == (64, 64, 3)
    assert any((images[0] != im).any() for im in images[1:])
    write_gif(images, tmp_path / "a.gif", fps=10)
    assert Image.open(tmp_path / "a.gif").n_frames == len(images)


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"])
def test_render_follows_the_body_with_the_track_camera(env_id):
    """Against the model file: the renderer draws through the camera named `track` (mode
    trackcom in Gymnasium's XML), not the free camera fixed where the episode starts."""
    import mujoco

    from replay.render import render_env

    env = render_env(make_record(env_id=env_id, steps=1), size=32)
    try:
        model = env.unwrapped.model
        track = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        assert track != -1
        assert model.cam_mode[track] == mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
        env.reset(seed=0)
        env.render()
        assert env.unwrapped.mujoco_renderer.camera_id == track
    finally:
        env.close()


def test_render_refuses_a_record_without_replay():
    from replay.render import frames

    rec = make_record()
    del rec["replay"]
    with pytest.raises(ValueError, match="no replay"):
        frames(rec, every=4, size=64)


def test_the_median_episode_of_a_cell(tmp_path):
    """By hand: returns 5, 1, 3, 9 in one cell give the lower middle one, 3; an odd cell its
    middle; records of other cells are ignored, and a missing cell names the cells there are."""
    from replay.render import median_record, read_records

    def rec(run, dataset, decoder, ret):
        return {"run_id": run, "dataset": dataset, "decoder": decoder, "raw_return": ret}

    rows = [rec("a", "hop", "pbs", 5.0), rec("b", "hop", "pbs", 1.0), rec("c", "hop", "pbs", 3.0),
            rec("d", "hop", "pbs", 9.0), rec("e", "hop", "beam", 100.0), rec("f", "cheetah", "pbs", 0.0)]
    (tmp_path / "records").mkdir()
    with open(tmp_path / "records" / "x.jsonl", "w") as f:
        f.write("\n".join(json.dumps(r) for r in rows) + "\n")
    records = read_records(tmp_path)
    assert len(records) == 6
    assert median_record(records, "hop", "pbs")["run_id"] == "c"
    assert median_record([rows[0], rows[1], rows[3]], "hop", "pbs")["run_id"] == "a"  # 1, 5, 9
    # equal returns: the run id decides
    tied = [rec("z", "hop", "pbs", 2.0), rec("y", "hop", "pbs", 2.0)]
    assert median_record(tied, "hop", "pbs")["run_id"] == "y"
    with pytest.raises(KeyError, match="cheetah/pbs"):
        median_record(records, "walker", "pbs")
