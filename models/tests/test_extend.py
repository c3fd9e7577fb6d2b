"""extend.onnx (T new tokens per row against a past KV cache) against the PyTorch full-window
forward (TT's algorithm), via ONNX Runtime, on the small model (K=3, M=2, V=10, 2 layers x 32)."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tt.export import cache_input_names, decode_step, extend_cases, extend_step

TOL = 1e-4
D, BLOCK = 7, 69  # the small model's transition dimension and block size


def session(path, **opts_kw):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    for k, v in opts_kw.items():
        setattr(opts, k, v)
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def reference(model, tokens):
    """PyTorch full-window logits [B, T, V+1] and keys / values [L, B, H, T, hd] (prefill)."""
    with torch.no_grad():
        t = torch.as_tensor(tokens)
        _, keys, values = model.prefill(t)
        return model(t).numpy(), keys.numpy(), values.numpy()


def caches_after_prefix(model, tokens, position, capacity, rng):
    """Stacked caches [L, B, H, C, hd]: the PyTorch prefill of tokens[:, :position] in the slots
    below `position`, large junk in every slot the graph must ignore."""
    c = model.cfg
    shape = (c.n_layer, tokens.shape[0], c.n_head, capacity, c.n_embd // c.n_head)
    ck = rng.standard_normal(shape).astype(np.float32) * 100
    cv = rng.standard_normal(shape).astype(np.float32) * 100
    _, keys, values = reference(model, tokens[:, :position])
    ck[:, :, :, :position], cv[:, :, :, :position] = keys, values
    return ck, cv


# (position, T): one token, a chunk ending on a value token (13), one starting on one (6), one
# spanning value token 6 and the transition boundary at 7, one over two boundaries, the whole
# window after its first token, the last transition of a full window
CASES = [(9, 1), (1, 1), (8, 6), (6, 2), (4, 5), (10, 11), (1, 68), (62, 7)]


def test_cases_cover_the_export_check():
    """The splits here include every split verify_graphs checks on this model."""
    assert set(extend_cases(D, BLOCK)) <= set(CASES)


@pytest.mark.parametrize("position,t", CASES)
@pytest.mark.parametrize("batch,junk", [(1, 0), (3, 5)])
def test_extend_matches_full_window(exported, small_model, position, t, batch, junk):
    model, _ = small_model
    c = model.cfg
    hd = c.n_embd // c.n_head
    rng = np.random.default_rng(position * 100 + t)
    tokens = rng.integers(0, c.vocab_size + 1, size=(batch, BLOCK), dtype=np.int64)
    ref, keys, values = reference(model, tokens)
    ck, cv = caches_after_prefix(model, tokens, position, position + t + junk, rng)
    chunk = tokens[:, position : position + t]
    logits, nk, nv = extend_step(session(exported / "extend.onnx"), chunk, position, ck, cv)
    assert logits.shape == (batch, t, c.vocab_size + 1)
    assert nk.shape == nv.shape == (c.n_layer, batch, c.n_head, t, hd)
    np.testing.assert_allclose(logits, ref[:, position : position + t], atol=TOL, rtol=0)
    np.testing.assert_allclose(nk, keys[:, :, :, position : position + t], atol=TOL, rtol=0)
    np.testing.assert_allclose(nv, values[:, :, :, position : position + t], atol=TOL, rtol=0)


def test_extend_from_position_zero_is_a_prefill(exported, small_model):
    """position 0 (no past slot valid, the whole cache junk) gives the full-window forward."""
    model, _ = small_model
    rng = np.random.default_rng(3)
    tokens = rng.integers(0, model.cfg.vocab_size + 1, size=(2, 20), dtype=np.int64)
    ref, keys, _ = reference(model, tokens)
    ck, cv = caches_after_prefix(model, tokens, 0, 24, rng)
    logits, nk, _ = extend_step(session(exported / "extend.onnx"), tokens, 0, ck, cv)
    np.testing.assert_allclose(logits, ref, atol=TOL, rtol=0)
    np.testing.assert_allclose(nk, keys, atol=TOL, rtol=0)


@pytest.mark.parametrize("position", [1, 6, 7, 30, 68])
def test_extend_of_one_token_equals_decode(exported, small_model, position):
    """Against decode.onnx on the same cache (and the full-window forward)."""
    model, _ = small_model
    rng = np.random.default_rng(position)
    tokens = rng.integers(0, model.cfg.vocab_size + 1, size=(4, BLOCK), dtype=np.int64)
    ck, cv = caches_after_prefix(model, tokens, position, BLOCK + 2, rng)
    step = tokens[:, position : position + 1]
    dec = decode_step(session(exported / "decode.onnx"), step, position, ck.copy(), cv.copy())
    ext = extend_step(session(exported / "extend.onnx"), step, position, ck, cv)
    np.testing.assert_allclose(ext[0][:, 0], dec[0], atol=TOL, rtol=0)
    np.testing.assert_allclose(ext[1], dec[1], atol=TOL, rtol=0)
    np.testing.assert_allclose(ext[2], dec[2], atol=TOL, rtol=0)
    np.testing.assert_allclose(ext[0][:, 0], reference(model, tokens)[0][:, position], atol=TOL, rtol=0)


def test_chained_chunks_rebuild_the_window(exported, small_model):
    """The host's re-fill: prefill a prefix, then extend chunk after chunk, each writing its new
    slots into the same buffers; every logit and the final cache equal the full-window pass."""
    model, _ = small_model
    rng = np.random.default_rng(11)
    tokens = rng.integers(0, model.cfg.vocab_size + 1, size=(3, BLOCK), dtype=np.int64)
    ref, keys, values = reference(model, tokens)
    ck, cv = caches_after_prefix(model, tokens, 5, BLOCK, rng)
    extend = session(exported / "extend.onnx")
    bounds = [5, 6, 13, 14, 30, 31, 55, BLOCK]
    for p, q in zip(bounds, bounds[1:]):
        logits, _, _ = extend_step(extend, tokens[:, p:q], p, ck, cv)
        np.testing.assert_allclose(logits, ref[:, p:q], atol=TOL, rtol=0, err_msg=f"chunk {p}..{q}")
    np.testing.assert_allclose(ck, keys, atol=TOL, rtol=0)
    np.testing.assert_allclose(cv, values, atol=TOL, rtol=0)


def test_extend_graph_signature(exported, small_model):
    """The format-3 contract: names and order of inputs and outputs, dynamic B, T and C."""
    c = small_model[0].cfg
    hd = c.n_embd // c.n_head
    ext = session(exported / "extend.onnx")
    inputs = {i.name: i for i in ext.get_inputs()}
    assert list(inputs) == ["tokens", "position", *cache_input_names(c.n_layer)]
    assert [o.name for o in ext.get_outputs()] == ["logits", "new_keys", "new_values"]
    assert inputs["tokens"].type == "tensor(int64)" and inputs["position"].type == "tensor(int64)"
    assert inputs["position"].shape == [1]
    for name in cache_input_names(c.n_layer):
        b, h, cap, d = inputs[name].shape
        assert isinstance(b, str) and isinstance(cap, str) and (h, d) == (c.n_head, hd)
        assert inputs[name].type == "tensor(float)"
    assert isinstance(inputs["tokens"].shape[1], str)


def test_extend_has_no_op_copying_the_cache(exported, small_model, tmp_path):
    """ONNX Runtime's profiler: no op of an extend call outputs a tensor as large as a layer's cache.

    An op that copied (scattered into, split, concatenated) a cache would have an output of at
    least B*H*C*hd elements; the chunk's own tensors (scores [B, H, T, C+T], MLP [B, T, 4E]) stay
    below that at T = 4.
    """
    c = small_model[0].cfg
    hd = c.n_embd // c.n_head
    b, cap, t = 8, 64, 4
    sess = session(exported / "extend.onnx", enable_profiling=True, profile_file_prefix=str(tmp_path / "extend"))
    ck = np.zeros((c.n_layer, b, c.n_head, cap, hd), np.float32)
    cv = np.zeros_like(ck)
    for p in (1, 9, 30):
        extend_step(sess, np.zeros((b, t), np.int64), p, ck, cv)
    events = json.loads(open(sess.end_profiling()).read())
    nodes = [e for e in events if e.get("cat") == "Node" and "output_type_shape" in e.get("args", {})]
    assert nodes, "the profiler recorded no node events"
    cache_elems = b * c.n_head * cap * hd
    for e in nodes:
        for out in e["args"]["output_type_shape"]:
            for shape in out.values():
                assert int(np.prod(shape)) < cache_elems, (e["name"], e["args"]["op_name"], shape)
