"""The exported graphs against the PyTorch full-window forward (TT's algorithm), via ONNX Runtime."""

import json
import subprocess
import sys

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tt.export import GRAPHS, WEIGHTS_FILE, ExportError, cache_input_names, decode_step, sha256_file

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
        logits, nk, nv = decode_step(decode, tokens[:, p : p + 1], p, ck, cv)
        assert logits.shape == (batch, c.vocab_size + 1)
        assert nk.shape == nv.shape == (c.n_layer, batch, c.n_head, 1, hd)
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
        logits, _, _ = decode_step(decode, tokens[:, p : p + 1], p, ck, cv)
        np.testing.assert_allclose(logits, ref[:, p], atol=TOL, rtol=0)


def test_model_json_matches_graphs(exported, small_model):
    model, edges = small_model
    meta = json.loads((exported / "model.json").read_text())
    c = model.cfg
    assert meta["format_version"] == 4
    assert (meta["observation_dim"], meta["action_dim"], meta["vocab_size"]) == (3, 2, 10)
    assert meta["transition_dim"] == 7 and meta["block_size"] == 69
    assert (meta["n_layer"], meta["n_head"], meta["n_embd"]) == (c.n_layer, c.n_head, c.n_embd)
    assert np.array_equal(np.array(meta["bin_edges"]), edges)
    assert meta["temperature"] == {"reward": 1.0, "value": 1.0}
    assert sorted(meta["graphs"]) == ["decode", "extend", "prefill"]
    for g in GRAPHS:
        assert meta["graphs"][g]["file"] == f"{g}.onnx"
        assert meta["graphs"][g]["sha256"] == sha256_file(exported / meta["graphs"][g]["file"])
    assert meta["weights"] == {"file": WEIGHTS_FILE, "sha256": sha256_file(exported / WEIGHTS_FILE)}
    assert meta["training"]["onnx_max_abs_diff"] <= TOL
    assert "previous_export" not in meta


def test_weights_file_holds_the_state_dict(exported, small_model):
    """The weights file is the model's state_dict, tensor for tensor, less the attention masks."""
    from safetensors.numpy import load_file

    model, _ = small_model
    got = load_file(str(exported / WEIGHTS_FILE))
    want = {k: v.numpy() for k, v in model.state_dict().items() if not k.endswith(".attn.mask")}
    assert sorted(got) == sorted(want)
    for k, v in want.items():
        assert got[k].dtype == np.float32 and np.array_equal(got[k], v), k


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


def test_decode_graph_reads_per_layer_caches_and_returns_one_slot(exported, small_model):
    """The version-2 signature: read-only per-layer caches in, only the new slot out."""
    c = small_model[0].cfg
    decode = session(exported / "decode.onnx")
    assert [i.name for i in decode.get_inputs()] == ["token", "position", *cache_input_names(c.n_layer)]
    assert [o.name for o in decode.get_outputs()] == ["logits", "new_keys", "new_values"]


def test_decode_has_no_op_copying_the_cache(exported, small_model, tmp_path):
    """ONNX Runtime's profiler: no op of a decode step outputs a tensor as large as a layer's cache.

    Compared against the cache size itself: an op that copied (scattered into, split, concatenated)
    a cache would have an output of at least B*H*C*hd elements.
    """
    c = small_model[0].cfg
    hd = c.n_embd // c.n_head
    b, cap = 8, 64
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.enable_profiling = True
    opts.profile_file_prefix = str(tmp_path / "decode")
    sess = ort.InferenceSession(str(exported / "decode.onnx"), opts, providers=["CPUExecutionProvider"])
    ck = np.zeros((c.n_layer, b, c.n_head, cap, hd), np.float32)
    cv = np.zeros_like(ck)
    tokens = np.zeros((b, 1), np.int64)
    for p in range(3):
        decode_step(sess, tokens, p, ck, cv)
    events = json.loads(open(sess.end_profiling()).read())
    nodes = [e for e in events if e.get("cat") == "Node" and "output_type_shape" in e.get("args", {})]
    assert nodes, "the profiler recorded no node events"
    cache_elems = b * c.n_head * cap * hd
    for e in nodes:
        for out in e["args"]["output_type_shape"]:
            for shape in out.values():
                assert int(np.prod(shape)) < cache_elems, (e["name"], e["args"]["op_name"], shape)


def format_2_copy(exported, model_dir):
    """A format-2-style directory: the export without extend.onnx and the weights file,
    format_version 2, an old decode graph (its bytes and hash stand for the graph being replaced)."""
    import shutil

    shutil.copytree(exported, model_dir)
    (model_dir / "extend.onnx").unlink()
    (model_dir / WEIGHTS_FILE).unlink()
    (model_dir / "decode.onnx").write_bytes(b"old")
    meta = json.loads((model_dir / "model.json").read_text())
    meta["format_version"] = 2
    del meta["graphs"]["extend"]
    del meta["weights"]
    meta["graphs"]["decode"]["sha256"] = sha256_file(model_dir / "decode.onnx")
    meta["temperature"] = {"reward": 0.5, "value": 2.0}
    meta["calibration"] = {"note": "kept"}
    (model_dir / "model.json").write_text(json.dumps(meta))
    return meta


def test_reexport_cli_of_format_2_keeps_metadata_and_weights(exported, tmp_path):
    """`python -m tt.export --model DIR` on a format-2 directory writes all three graphs, keeps
    model.json's other fields, records the replaced graphs' hashes and leaves state.pt byte-equal."""
    model_dir = tmp_path / "m"
    meta = format_2_copy(exported, model_dir)
    state = (model_dir / "state.pt").read_bytes()
    r = run_cli("tt.export", "--model", str(model_dir))
    assert r.returncode == 0, r.stderr
    new = json.loads((model_dir / "model.json").read_text())
    assert new["format_version"] == 4
    assert new["previous_export"] == {"format_version": 2, "graphs": meta["graphs"]}
    assert new["weights"]["sha256"] == sha256_file(model_dir / WEIGHTS_FILE)
    assert new["temperature"] == {"reward": 0.5, "value": 2.0} and new["calibration"] == {"note": "kept"}
    assert new["bin_edges"] == meta["bin_edges"] and new["dataset"] == meta["dataset"]
    for g in GRAPHS:
        assert new["graphs"][g] == {"file": f"{g}.onnx", "sha256": sha256_file(model_dir / f"{g}.onnx")}
    assert (model_dir / "decode.onnx").read_bytes() != b"old"
    assert new["training"]["onnx_max_abs_diff"] <= TOL  # the new graphs passed the parity check
    assert (model_dir / "state.pt").read_bytes() == state
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # the scratch directory is gone


def test_reexport_refuses_when_the_weights_change(exported, tmp_path, monkeypatch):
    """Unit test of the guard: an export step that rewrote state.pt fails the re-export, and the
    directory's graphs and model.json stay as they were. (The export itself is replaced by one
    that only touches state.pt.)"""
    import tt.export

    model_dir = tmp_path / "m"
    format_2_copy(exported, model_dir)
    before = {p.name: p.read_bytes() for p in model_dir.iterdir() if p.name != "state.pt"}

    def rewriting_export(model, out_dir, *args, **kwargs):
        with open(model_dir / "state.pt", "ab") as f:
            f.write(b"\0")
        return {}

    monkeypatch.setattr(tt.export, "export_model", rewriting_export)
    with pytest.raises(ExportError, match="state.pt changed"):
        tt.export.reexport(model_dir)
    assert {p.name: p.read_bytes() for p in model_dir.iterdir() if p.name != "state.pt"} == before


def test_decode_bench_writes_the_slot_and_profiles(exported):
    """tt.decode_bench runs the current export (format 2's decode graph); its profile has the
    graph's matrix products."""
    from tt.decode_bench import measure

    ms, per_op = measure(exported, batch=2, position=3, threads=1, reps=2)
    assert ms > 0 and any("MatMul" in op for op in per_op)
    assert "ScatterElements" not in per_op and "Split" not in per_op


def test_add_weights_brings_format_3_to_4_keeping_the_graphs(exported, tmp_path):
    """`tt.export --add-weights` on a format 3 directory: the graphs stay byte-equal, the weights
    file is the state_dict, and model.json records the step; a format 4 model is refused."""
    import shutil

    model_dir = tmp_path / "m"
    shutil.copytree(exported, model_dir)
    (model_dir / WEIGHTS_FILE).unlink()
    meta = json.loads((model_dir / "model.json").read_text())
    meta["format_version"] = 3
    del meta["weights"]
    (model_dir / "model.json").write_text(json.dumps(meta))
    graphs = {g: (model_dir / f"{g}.onnx").read_bytes() for g in GRAPHS}
    r = run_cli("tt.export", "--model", str(model_dir), "--add-weights")
    assert r.returncode == 0, r.stderr
    new = json.loads((model_dir / "model.json").read_text())
    assert new["format_version"] == 4 and new["graphs"] == meta["graphs"]
    assert new["weights"]["sha256"] == sha256_file(model_dir / WEIGHTS_FILE)
    assert new["previous_export"]["format_version"] == 3
    assert new["previous_export"]["weights_check_max_abs_diff"] <= TOL
    assert {g: (model_dir / f"{g}.onnx").read_bytes() for g in GRAPHS} == graphs
    assert (model_dir / WEIGHTS_FILE).read_bytes() == (exported / WEIGHTS_FILE).read_bytes()
    again = run_cli("tt.export", "--model", str(model_dir), "--add-weights")
    assert again.returncode != 0 and "format 3" in again.stderr
