"""Training: resumption reproduces an uninterrupted run exactly; the finished run exports."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import tiny_config
from tt.train import TrainConfig, Trainer, schedule

TINY = tiny_config()


def params(trainer):
    return {k: v.clone() for k, v in trainer.model.state_dict().items()}


def test_resume_reproduces_straight_run(synthetic_dataset, tmp_path):
    straight = Trainer(synthetic_dataset, tmp_path / "a", TINY)
    straight.run()
    assert straight.step == 12 and len(straight.history) == 3

    first = Trainer(synthetic_dataset, tmp_path / "b", TINY)
    first.run(stop_after=6)  # mid-epoch: the data order and RNG states must survive
    assert first.step == 6
    del first
    resumed = Trainer(synthetic_dataset, tmp_path / "b", TINY)
    assert resumed.step == 6
    resumed.run()
    a, b = params(straight), params(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert straight.history == [dict(h, seconds=s["seconds"]) for h, s in zip(resumed.history, straight.history)]
    # and the run did learn something: parameters moved from their initialisation
    fresh = Trainer(synthetic_dataset, tmp_path / "c", TINY)
    assert not torch.equal(params(fresh)["head.weight"], a["head.weight"])


def test_checkpoint_with_other_settings_is_refused(synthetic_dataset, tmp_path):
    Trainer(synthetic_dataset, tmp_path, TINY).run(stop_after=1)
    with pytest.raises(RuntimeError, match="other settings"):
        Trainer(synthetic_dataset, tmp_path, replace(TINY, lr=1e-3))


def test_checkpoint_from_before_a_new_setting_resumes(synthetic_dataset, tmp_path):
    """A setting added later (attn_dropout) is read as its default from an older checkpoint."""
    Trainer(synthetic_dataset, tmp_path, TINY).run(stop_after=1)
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    del ck["train_config"]["attn_dropout"]
    torch.save(ck, tmp_path / "checkpoint.pt")
    assert Trainer(synthetic_dataset, tmp_path, TINY).step == 1
    with pytest.raises(RuntimeError, match="other settings"):
        Trainer(synthetic_dataset, tmp_path, replace(TINY, attn_dropout=0.0))


def test_checkpoint_on_other_data_is_refused(synthetic_dataset, tmp_path, tmp_path_factory):
    """A checkpoint names its dataset's sha256 and refuses to resume on different data."""
    from conftest import synthetic_episodes, write_minari

    Trainer(synthetic_dataset, tmp_path, TINY).run(stop_after=1)
    other = write_minari(tmp_path_factory.mktemp("other"), synthetic_episodes(seed=1))
    with pytest.raises(RuntimeError, match="made on a dataset with sha256"):
        Trainer(other, tmp_path, TINY)
    assert Trainer(synthetic_dataset, tmp_path, TINY).step == 1


def test_checkpoint_without_a_dataset_hash_resumes_with_a_warning(synthetic_dataset, tmp_path, caplog):
    Trainer(synthetic_dataset, tmp_path, TINY).run(stop_after=1)
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    del ck["dataset_sha256"]
    torch.save(ck, tmp_path / "checkpoint.pt")
    with caplog.at_level("WARNING"):
        assert Trainer(synthetic_dataset, tmp_path, TINY).step == 1
    assert "does not record its dataset's sha256" in caplog.text


def test_schedule_warmup_cosine_floor():
    cfg = TrainConfig(warmup_epochs=1, decay_epochs=5)
    lrs = [schedule(s, cfg, 10, 8) for s in range(80)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(lrs[10:50], lrs[11:50]))
    assert lrs[49] == pytest.approx(0.1, abs=2e-3) and min(lrs) >= 0.1 and lrs[79] == 0.1


def test_weight_decay_groups_follow_tt(synthetic_dataset, tmp_path):
    t = Trainer(synthetic_dataset, tmp_path, TINY)
    names = {id(p): n for n, p in t.model.named_parameters()}
    decay = {names[id(p)] for p in t.opt.param_groups[0]["params"]}
    assert "head.weight" in decay and "blocks.0.attn.key.weight" in decay and "blocks.0.mlp.0.weight" in decay
    assert not any(n.endswith("bias") or "ln" in n or n in ("tok_emb.weight", "pos_emb") for n in decay)
    assert len(decay) + len(t.opt.param_groups[1]["params"]) == len(names)


def test_finished_run_exports(trained):
    t, out, meta = trained
    on_disk = json.loads((out / "model.json").read_text())
    assert on_disk["graphs"] == meta["graphs"]
    assert on_disk["training"]["heldout_loss"] == t.history[-1]["heldout_loss"]
    assert on_disk["dataset"]["transitions"] == t.n_transitions and len(on_disk["dataset"]["sha256"]) == 64
    assert np.array_equal(np.array(on_disk["bin_edges"]), t.disc.edges.T)
    assert on_disk["block_size"] == 3 * 7 - 1 and on_disk["env"] == "Synthetic-v0"


def test_zero_width_value_bins_refused_unless_allowed(tmp_path):
    from conftest import synthetic_episodes, write_minari
    from tt.discretizer import ZeroWidthValueBin

    # 40 episodes of 8 steps: 40 exact zeros (R at each episode end) fill whole value bins
    ds = write_minari(tmp_path / "minari", synthetic_episodes(n_episodes=40, length=8))
    with pytest.raises(ZeroWidthValueBin, match="allow-zero-width-value-bins"):
        Trainer(ds, tmp_path / "a", TINY)
    t = Trainer(ds, tmp_path / "b", replace(TINY, check_value_bins=False))
    assert np.any(np.diff(t.disc.edges[:, -1]) == 0)


def test_env_id_from_minari_metadata(synthetic_dataset):
    from tt.train import env_id_of

    assert env_id_of(synthetic_dataset) == "Synthetic-v0"
    assert env_id_of(synthetic_dataset / "data" / "main_data.hdf5") == "Synthetic-v0"
