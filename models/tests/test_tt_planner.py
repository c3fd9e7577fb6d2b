"""tt.tt_planner, the PyTorch port of TT's own planner (the speed reference of the Rust benches).

References: ONNX Runtime running the exported prefill.onnx (an independent implementation of the
same network) for the per-token logits; TT's crop rule restated as arithmetic for the windows;
hand-derived values from the definitions of TT's cdf filter, top-k filter and expectation.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tt import tt_planner
from tt.tt_planner import Settings, beam_plan, bin_midpoints, cdf_filter, crop_window, expectation, top_k_filter

SMALL_SETTINGS = Settings(horizon=3, beam_width=4, n_expand=2, max_context_transitions=5, cdf_act=0.6)


@pytest.fixture(scope="module")
def planner_model(exported):
    return tt_planner.load_model_dir(exported)


@pytest.fixture(scope="module")
def traced_plan(planner_model):
    """One plan on the small model (K=3, M=2, V=10, D=7) with every forward pass recorded."""
    model, mids, _ = planner_model
    prefix = torch.tensor([tt_planner.random_prefix(model.cfg, 5, seed=0)])
    trace = []
    torch.manual_seed(0)
    plan = beam_plan(model, prefix, mids, SMALL_SETTINGS, trace=trace)
    return prefix, plan, trace


def test_forward_logits_match_onnx_prefill(exported, traced_plan):
    # reference: ONNX Runtime's prefill.onnx on the same cropped windows (last position)
    _, _, trace = traced_plan
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(exported / "prefill.onnx"), opts, providers=["CPUExecutionProvider"])
    worst = 0.0
    for _, window, logits in trace:
        onnx_logits = sess.run(None, {"tokens": window.numpy()})[0][:, -1]
        worst = max(worst, float(np.abs(onnx_logits - logits.numpy()).max()))
    assert worst <= 1e-5, f"max |planner - onnx| = {worst}"
    # a plan of horizon 3: 3 x (M + 2) tokens for actions, rewards, values and 2 x K for observations
    assert len(trace) == 3 * (2 + 2) + 2 * 3


def test_windows_are_cropped_by_whole_transitions(planner_model, traced_plan):
    # reference: TT's rule, at most max_context * D - 1 tokens, starting at an s^0 token
    model, _, _ = planner_model
    d = model.cfg.transition_dim
    limit = SMALL_SETTINGS.max_context_transitions * d - 1
    _, _, trace = traced_plan
    lengths = []
    for full_length, window, _ in trace:
        n = window.shape[1]
        assert n <= limit
        assert (full_length - n) % d == 0, "window does not start at an s^0 token"
        # the prefix (38 tokens) is over the limit (34) from the start: every window is cropped,
        # and by as few whole transitions as fit (one more would have exceeded the limit)
        assert n + d > limit, f"cropped {full_length - n} tokens of {full_length}, more than needed"
        lengths.append(n)
    # 38 - 7 = 31 at first; once past 34, a crop of one transition gives 28: every length in 28..34
    assert lengths[0] == 38 - d and sorted(set(lengths)) == list(range(limit - d + 1, limit + 1))


def test_crop_window_arithmetic():
    x = torch.arange(40).view(1, 40)
    assert crop_window(x, 69, 34, 7)[0, 0].item() == 7  # 6 too long -> one transition
    assert crop_window(x, 69, 33, 7)[0, 0].item() == 7  # 7 too long -> one transition
    assert crop_window(x, 69, 32, 7)[0, 0].item() == 14  # 8 too long -> two transitions
    assert crop_window(x, 39, None, 7)[0, 0].item() == 7  # block size alone
    assert crop_window(x, 69, 40, 7).shape[1] == 40  # fits: untouched


def test_cdf_filter_closed_form():
    # probabilities 0.3, 0.1, 0.4, 0.2: ascending 0.1, 0.2, 0.3, 0.4, cumulative 0.1, 0.3, 0.6, 1.0
    probs = torch.tensor([[0.3, 0.1, 0.4, 0.2]], dtype=torch.float64)
    logits = probs.log()
    # threshold 0.5: the last cumulative sum below it is 0.3 (prob 0.2): 0.1 and 0.2 masked
    out = cdf_filter(logits, 0.5)
    expected = torch.tensor([[math.log(0.3), -1000.0, math.log(0.4), -1000.0]], dtype=torch.float64)
    torch.testing.assert_close(out, expected)
    # threshold 0.7: cumulative 0.6 < 0.7, so 0.3 goes too; only 0.4 is left
    out = cdf_filter(logits, 0.7)
    assert out[0].tolist() == [-1000.0, -1000.0, pytest.approx(math.log(0.4)), -1000.0]
    # threshold 0.05: no cumulative sum below it; TT's argmax of all zeros picks the smallest
    out = cdf_filter(logits, 0.05)
    assert out[0].tolist() == [pytest.approx(math.log(0.3)), -1000.0, pytest.approx(math.log(0.4)), pytest.approx(math.log(0.2))]
    # the mask value is -1000 (not -inf): the masked tokens keep exp(-1000 - max) = 0 probability
    assert torch.isfinite(cdf_filter(logits, 0.5)).all()


def test_top_k_filter_closed_form():
    logits = torch.tensor([[1.0, 3.0, 2.0, 0.0], [0.0, -1.0, 5.0, 4.0]])
    out = top_k_filter(logits, 2)
    inf = float("inf")
    assert out.tolist() == [[-inf, 3.0, 2.0, -inf], [-inf, -inf, 5.0, 4.0]]


def test_expectation_drops_stop_without_renormalising():
    # V = 3, edges 0, 1, 3, 6 -> midpoints 0.5, 2, 4.5; probs over V + 1 columns (the last: stop)
    mids = bin_midpoints(np.array([[0.0, 1.0, 3.0, 6.0]]))[0]
    assert mids.tolist() == [0.5, 2.0, 4.5]
    probs = torch.tensor([[0.1, 0.2, 0.3, 0.4]])
    # 0.1 * 0.5 + 0.2 * 2 + 0.3 * 4.5 = 1.8 (renormalised it would be 3.0)
    assert expectation(probs, mids).item() == pytest.approx(1.8, abs=1e-6)


def test_reward_value_step_keeps_raw_softmax(planner_model):
    # reference: the model's own forward; k = 1 samples the argmax, the returned probs are unfiltered
    model, _, _ = planner_model
    x = torch.tensor([tt_planner.random_prefix(model.cfg, 2, seed=3) + [1, 2]])
    with torch.no_grad():
        logits = model(x)[:, -1]
        token, raw = tt_planner.sample_token(model, x, None, top_k=1, cdf=None)
    torch.testing.assert_close(raw, logits.softmax(-1))
    assert token.item() == logits.argmax().item()


def test_plan_copies_attention_maps_like_tt(planner_model, traced_plan):
    # reference: TT's attention keeps `att.clone()` of the last forward pass in every layer
    model, _, _ = planner_model
    _, _, trace = traced_plan
    last_window = trace[-1][1]
    for block in model.blocks:
        drop = block.attn.attn_drop
        b, t = last_window.shape
        assert drop.attn_map.shape == (b, model.cfg.n_head, t, t)
        torch.testing.assert_close(drop.attn_map.sum(-1), torch.ones(drop.attn_map.shape[:-1]))
        assert not drop._forward_hooks, "the planner left its hooks on the model"


def test_plan_is_deterministic_for_a_seed(planner_model, traced_plan):
    model, mids, _ = planner_model
    prefix, first, _ = traced_plan
    torch.manual_seed(0)
    again = beam_plan(model, prefix, mids, SMALL_SETTINGS)
    assert torch.equal(first, again)
    assert first.shape == (SMALL_SETTINGS.horizon, model.cfg.transition_dim)
    torch.manual_seed(1)
    other = beam_plan(model, prefix, mids, SMALL_SETTINGS)
    assert not torch.equal(first, other), "the torch seed does not reach the sampler"


def cli_env():
    return {**os.environ, "PYTHONPATH": str(tt_planner.__file__).rsplit("/tt/", 1)[0]}


def test_cli_writes_timings(exported, tmp_path):
    prefix = tmp_path / "prefix.json"
    prefix.write_text(json.dumps({"prefix": tt_planner.random_prefix(tt_planner.load_model_dir(exported)[0].cfg, 5, 1)}))
    out = tmp_path / "t.json"
    args = ["-m", "tt.tt_planner", "--model", str(exported), "--horizon", "2", "--beam-width", "4",
            "--reps", "2", "--threads", "1", "--prefix-json", str(prefix), "--json", str(out)]
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=cli_env())
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert len(res["seconds_per_step"]) == 2 and res["median"] > 0 and res["threads"] == 1
    assert res["settings"]["horizon"] == 2 and res["prefix_tokens"] == 38
    # a prefix not ending in a whole observation is refused with a message naming the file
    prefix.write_text(json.dumps({"prefix": [0, 1]}))
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=cli_env())
    assert r.returncode == 2 and "prefix.json" in r.stderr and "whole observation" in r.stderr
