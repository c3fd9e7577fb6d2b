"""The exported graphs against the PyTorch full-window forward (TT's algorithm), via ONNX Runtime."""

import json
import subprocess
import sys

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tt.export import sha256_file

TOL = 1e-4


def session(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def torch_logits(model, tokens):
    with torch.no_grad():
        return model(torch.as_tensor(tokens)).numpy()


@pytest.mark.parametrize("batch,length", [(1, 1), (4, 7), (2, 30), (3, 69)])
def test_prefill_matches_pytorch(exported, small_model, batch, length):
    model, _ = small_model
    rng = np.random.default_rng(batch * 100 + length)
    tokens = rng.integers(0, model.cfg.vocab_size + 1, size=(batch, length), dtype=np.int64)
    logits, keys, values = session(exported / "prefill.onnx").run(None, {"tokens": tokens})
    c = model.cfg
    hd = c.n_embd // c.n_head
    assert logits.shape == (batch, length, c.vocab_size + 1)
    assert keys.shape == values.shape == (c.n_layer, batch, c.n_head, length, hd)
    np.testing.assert_allclose(logits, torch_logits(model, tokens), atol=TOL, rtol=0)


@pytest.mark.parametrize("batch,capacity", [(1, 69), (5, 80)])
def test_decode_from_empty_cache_matches_pytorch(exported, small_model, batch, capacity):
    model, _ = small_model
    c = model.cfg
    hd = c.n_embd // c.n_head
    rng = np.random.default_rng(capacity)
    tokens = rng.integers(0, c.vocab_size + 1, size=(batch, c.block_size), dtype=np.int64)
    ref = torch_logits(model, tokens)
    decode = session(exported / "decode.onnx")
    ck = np.zeros((c.n_layer, batch, c.n_head, capacity, hd), np.float32)
    cv = np.zeros_like(ck)
    for p in range(c.block_size):
        logits, ck, cv = decode.run(
            None,
            {"token": tokens[:, p : p + 1], "position": np.array([p]), "cache_keys": ck, "cache_values": cv},
        )
        assert logits.shape == (batch, c.vocab_size + 1)
        np.testing.assert_allclose(logits, ref[:, p], atol=TOL, rtol=0, err_msg=f"position {p}")
    # the filled cache equals the prefill keys/values; untouched slots stay as given
    _, keys, values = session(exported / "prefill.onnx").run(None, {"tokens": tokens})
    np.testing.assert_allclose(ck[:, :, :, : c.block_size], keys, atol=TOL, rtol=0)
    np.testing.assert_allclose(cv[:, :, :, : c.block_size], values, atol=TOL, rtol=0)
    assert not ck[:, :, :, c.block_size :].any()


def test_decode_after_prefill_ignores_slots_above_position(exported, small_model):
    """Prefill a prefix, then decode the rest with garbage in the unused slots."""
    model, _ = small_model
    c = model.cfg
    rng = np.random.default_rng(7)
    tokens = rng.integers(0, c.vocab_size, size=(3, 40), dtype=np.int64)
    ref = torch_logits(model, tokens)
    _, keys, values = session(exported / "prefill.onnx").run(None, {"tokens": tokens[:, :20]})
    cap = 50
    ck = rng.standard_normal(keys.shape[:3] + (cap, keys.shape[4])).astype(np.float32) * 100
    cv = rng.standard_normal(ck.shape).astype(np.float32) * 100
    ck[:, :, :, :20], cv[:, :, :, :20] = keys, values
    decode = session(exported / "decode.onnx")
    for p in range(20, 40):
        logits, ck, cv = decode.run(
            None, {"token": tokens[:, p : p + 1], "position": np.array([p]), "cache_keys": ck, "cache_values": cv}
        )
        np.testing.assert_allclose(logits, ref[:, p], atol=TOL, rtol=0)


def test_model_json_matches_graphs(exported, small_model):
    model, edges = small_model
    meta = json.loads((exported / "model.json").read_text())
    c = model.cfg
    assert meta["format_version"] == 1
    assert (meta["observation_dim"], meta["action_dim"], meta["vocab_size"]) == (3, 2, 10)
    assert meta["transition_dim"] == 7 and meta["block_size"] == 69
    assert (meta["n_layer"], meta["n_head"], meta["n_embd"]) == (c.n_layer, c.n_head, c.n_embd)
    assert np.array_equal(np.array(meta["bin_edges"]), edges)
    assert meta["temperature"] == {"reward": 1.0, "value": 1.0}
    for g in ("prefill", "decode"):
        assert meta["graphs"][g]["sha256"] == sha256_file(exported / meta["graphs"][g]["file"])
    assert meta["training"]["onnx_max_abs_diff"] <= TOL


def run_cli(*args):
    env = {"PYTHONPATH": str(__import__("conftest").MODELS), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", *args], env=env, capture_output=True, text=True)


def test_reference_logits_cli(exported, small_model, tmp_path):
    model, _ = small_model
    windows = [[1, 2, 3, 4, 5, 6, 7, 8, 9], [10], list(range(10)) * 3]
    (tmp_path / "in.json").write_text(json.dumps({"windows": windows}))
    r = run_cli("tt.reference_logits", "--model", str(exported), "--input", str(tmp_path / "in.json"),
                "--output", str(tmp_path / "out.json"))
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "out.json").read_text())["logits"]
    assert [len(w) for w in out] == [len(w) for w in windows]
    for w, got in zip(windows, out):
        np.testing.assert_array_equal(np.array(got, np.float32), torch_logits(model, [w])[0])


@pytest.mark.parametrize("windows", [[[11]], [[]], [[0] * 70], [[1.5]], "x"])
def test_reference_logits_rejects_bad_windows(exported, tmp_path, windows, capsys):
    from tt.reference_logits import main

    (tmp_path / "in.json").write_text(json.dumps({"windows": windows}))
    rc = main(["--model", str(exported), "--input", str(tmp_path / "in.json"), "--output", str(tmp_path / "out.json")])
    assert rc == 2 and "bad input" in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()
