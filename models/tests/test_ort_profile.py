"""tt.ort_profile: the inputs it builds match the graphs' signatures, and its per-operator shares
come from ONNX Runtime's own profile of the run."""

import json

import pytest

from tt.ort_profile import _session, feed_for, main, op_shares


@pytest.mark.parametrize("graph,tokens", [("decode", 1), ("extend", 3)])
def test_feed_runs_the_graph_at_the_asked_shapes(exported, graph, tokens):
    meta = json.loads((exported / "model.json").read_text())
    session = _session(exported / f"{graph}.onnx", 1, None)
    feed = feed_for(session, meta, batch=5, capacity=12, position=4, tokens=tokens)
    logits = session.run(None, feed)[0]
    # decode returns [B, V+1]; extend [B, T, V+1]: the batch and vocabulary come from the feed
    assert logits.shape[0] == 5 and logits.shape[-1] == meta["vocab_size"] + 1
    if graph == "extend":
        assert logits.shape[1] == tokens


def test_op_shares_are_the_profile_kernel_times(exported, tmp_path):
    meta = json.loads((exported / "model.json").read_text())
    session = _session(exported / "decode.onnx", 1, str(tmp_path))
    session.run(None, feed_for(session, meta, batch=4, capacity=10, position=3, tokens=1))
    shares = op_shares(session.end_profiling())
    # Compared against the exported graph itself: every profiled operator type is one of its nodes'.
    import onnx

    graph_ops = {n.op_type for n in onnx.load(str(exported / "decode.onnx")).graph.node}
    assert abs(sum(shares.values()) - 1.0) < 1e-9
    assert "MatMul" in shares or "FusedMatMul" in shares
    fused = {"FusedMatMul", "BiasGelu", "SkipLayerNormalization", "FastGelu", "Gelu"}
    assert set(shares) <= graph_ops | fused


def test_main_prints_one_line_per_batch(exported, capsys):
    assert main(["--model", str(exported), "--batch", "1", "3", "--capacity", "8", "--position", "2",
                 "--threads", "1", "--top", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [l.split()[1] for l in lines[:2]] == ["B=1", "B=3"]
    assert lines[2].startswith("kernel time per operator type at B=3")
