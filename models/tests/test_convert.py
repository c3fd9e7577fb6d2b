"""The converter on a directory laid out exactly like TT's logs/<dataset>/gpt/pretrained/, written
with stand-in classes registered under TT's module paths (so the pickles name `trajectory.*`),
then read back with those modules gone."""

import collections.abc
import json
import math
import pickle
import sys
import types

import numpy as np
import onnxruntime as ort
import pytest
import torch

from conftest import synthetic_episodes, write_d4rl
from tt.convert import ConvertError, convert, load_config_pickle, main
from tt.dataset import joined_rows, load_episodes
from tt.model import GPT, GPTConfig


def tt_modules():
    """Minimal look-alikes of TT's Config (class + kwargs, a Mapping) and configured classes."""
    cfg_mod = types.ModuleType("trajectory.utils.config")

    class Config(collections.abc.Mapping):
        def __init__(self, _class, verbose=True, savepath=None, **kwargs):
            self._class = _class
            self._dict = dict(kwargs)
            if savepath is not None:
                with open(savepath, "wb") as f:
                    pickle.dump(self, f)

        def __getattr__(self, attr):
            if attr == "_dict" and "_dict" not in vars(self):
                self._dict = {}
            try:
                return self._dict[attr]
            except KeyError:
                raise AttributeError(attr)

        def __getitem__(self, k):
            return self._dict[k]

        def __iter__(self):
            return iter(self._dict)

        def __len__(self):
            return len(self._dict)

    Config.__module__, Config.__qualname__ = cfg_mod.__name__, "Config"
    cfg_mod.Config = Config
    mods = {"trajectory.utils.config": cfg_mod}
    for modname, cls in [("trajectory.models.transformers", "GPT"), ("trajectory.datasets.sequence", "DiscretizedDataset"),
                         ("trajectory.utils.training", "Trainer")]:
        m = types.ModuleType(modname)
        c = type(cls, (), {"__module__": modname, "__qualname__": cls})
        setattr(m, cls, c)
        mods[modname] = m
    for name in ("trajectory", "trajectory.utils", "trajectory.models", "trajectory.datasets"):
        mods[name] = types.ModuleType(name)
    return mods


@pytest.fixture()
def tt_checkpoint(tmp_path, monkeypatch):
    episodes = synthetic_episodes(n_episodes=8, length=60)
    data = write_d4rl(tmp_path / "synthetic-medium-v2.hdf5", episodes)
    src = tmp_path / "logs" / "synthetic-medium-v2" / "gpt" / "pretrained"
    src.mkdir(parents=True)
    k, m, v, d = 3, 2, 10, 7
    mods = tt_modules()
    with monkeypatch.context() as mp:
        for name, mod in mods.items():
            mp.setitem(sys.modules, name, mod)
        Config = mods["trajectory.utils.config"].Config
        Config(mods["trajectory.models.transformers"].GPT, savepath=src / "model_config.pkl",
               vocab_size=v, block_size=10 * d - 1, n_layer=2, n_head=2, n_embd=2 * 16,
               observation_dim=k, action_dim=m, transition_dim=d, action_weight=5, reward_weight=1,
               value_weight=1, embd_pdrop=0.1, resid_pdrop=0.1, attn_pdrop=0.1)
        Config(mods["trajectory.datasets.sequence"].DiscretizedDataset, savepath=src / "data_config.pkl",
               env="synthetic-medium-v2", N=v, penalty=-100, sequence_length=10, step=1, discount=0.99,
               discretizer="QuantileDiscretizer")
        Config(mods["trajectory.utils.training"].Trainer, savepath=src / "trainer_config.pkl",
               batch_size=256, learning_rate=6e-4, betas=(0.9, 0.95), grad_norm_clip=1.0, weight_decay=0.1,
               warmup_tokens=1000, final_tokens=20000, lr_decay=True, num_workers=0, device="cuda")
    assert "trajectory" not in sys.modules  # the converter must work without TT's package
    (src / "args.json").write_text(json.dumps({"dataset": "synthetic-medium-v2", "N": v, "n_embd": 16}))
    cfg = GPTConfig(vocab_size=v, observation_dim=k, action_dim=m, block_size=10 * d - 1, n_layer=2, n_head=2,
                    n_embd=32)
    states = {}
    for epoch in (0, 8, 12):  # 12 is the latest (not the lexicographic last)
        torch.manual_seed(epoch)
        model = GPT(cfg)
        with torch.no_grad():
            model.pos_emb.normal_(0, 0.02)
        states[epoch] = model.state_dict()
        torch.save(states[epoch], src / f"state_{epoch}.pt")
    return src, data, states, episodes


def test_pickles_read_without_tt(tt_checkpoint):
    src, *_ = tt_checkpoint
    raw = (src / "model_config.pkl").read_bytes()
    assert b"trajectory.utils.config" in raw and b"trajectory.models.transformers" in raw
    cfg = load_config_pickle(src / "model_config.pkl")
    assert cfg["_class"] == "trajectory.models.transformers.GPT"
    assert cfg["vocab_size"] == 10 and cfg["n_embd"] == 32 and cfg["transition_dim"] == 7
    data = load_config_pickle(src / "data_config.pkl")
    assert data["env"] == "synthetic-medium-v2" and data["penalty"] == -100 and data["discount"] == 0.99


def test_convert_round_trip(tt_checkpoint, tmp_path):
    src, data, states, episodes = tt_checkpoint
    out = tmp_path / "converted"
    meta = convert(src.parents[1], out, dataset=data)
    assert meta["training"]["epoch"] == 12 and meta["name"] == "tt-synthetic-medium-v2"
    # weights: the latest state_dict, unchanged
    blob = torch.load(out / "state.pt", weights_only=False)
    for key, t in states[12].items():
        assert torch.equal(blob["state_dict"][key], t), key
    # edges: TT's rule on TT's rows (its loader drops the flat file's last row), computed here directly
    eps = load_episodes(data, drop_incomplete=False)
    eps[-1] = {k: v[:-1] for k, v in eps[-1].items()}
    rows = np.concatenate([joined_rows(e, 0.99, -100.0) for e in eps])
    assert rows.shape[0] == sum(len(e["rewards"]) for e in episodes) - 1
    p = math.ceil(len(rows) / 10)
    expect = np.stack([np.r_[np.sort(c)[::p], c.max()] for c in rows.T])
    np.testing.assert_array_equal(np.array(meta["bin_edges"]), expect)
    # graphs compute the latest checkpoint's logits
    model = GPT(GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=69, n_layer=2, n_head=2,
                          n_embd=32))
    model.load_state_dict(states[12])
    model.eval()
    tokens = np.random.default_rng(0).integers(0, 11, size=(2, 40))
    got = ort.InferenceSession(str(out / "prefill.onnx"), providers=["CPUExecutionProvider"]).run(
        ["logits"], {"tokens": tokens})[0]
    with torch.no_grad():
        np.testing.assert_allclose(got, model(torch.as_tensor(tokens)).numpy(), atol=1e-4, rtol=0)


def test_convert_errors(tt_checkpoint, tmp_path):
    src, data, _, _ = tt_checkpoint
    with pytest.raises(ConvertError, match="state_3.pt"):
        convert(src, tmp_path / "x", dataset=data, epoch=3)
    bad = tmp_path / "edges.json"
    bad.write_text(json.dumps([[0.0, 1.0]] * 7))
    with pytest.raises(ConvertError, match="edges shape"):
        convert(src, tmp_path / "x", edges_file=bad)
    assert main(["--checkpoint", str(tmp_path), "--out", str(tmp_path / "y"), "--edges", str(bad)]) == 2
    assert not (tmp_path / "x" / "model.json").exists()


def test_convert_with_saved_edges(tt_checkpoint, tmp_path):
    src, _, states, _ = tt_checkpoint
    edges = np.sort(np.random.default_rng(5).standard_normal((7, 11)), axis=1)
    (tmp_path / "edges.json").write_text(json.dumps(edges.tolist()))
    assert main(["--checkpoint", str(src), "--out", str(tmp_path / "o"), "--edges", str(tmp_path / "edges.json"),
                 "--epoch", "8"]) == 0
    meta = json.loads((tmp_path / "o" / "model.json").read_text())
    assert np.array_equal(np.array(meta["bin_edges"]), edges) and meta["training"]["epoch"] == 8
    assert meta["discount"] == 0.99 and meta["dataset"]["sha256"] is None
    saved = torch.load(tmp_path / "o" / "state.pt", weights_only=False)["state_dict"]
    assert torch.equal(saved["head.weight"], states[8]["head.weight"])
