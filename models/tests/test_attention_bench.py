"""tt.attention_bench: ONNX Runtime's contrib MultiHeadAttention, given the cache as past and TT's
mask as an additive bias, and the softmax written out with a masked exp both compute the
attention of the exported graphs' formulation (compared against that formulation, exported from
PyTorch, within 1e-5)."""

from argparse import Namespace

import numpy as np
import pytest

from tt.attention_bench import compare, inputs, masks


@pytest.mark.parametrize("batch,tokens,position", [(3, 1, 5), (2, 4, 7), (1, 6, 0)])
def test_fused_attention_matches_the_graphs(batch, tokens, position):
    args = Namespace(batch=batch, tokens=tokens, capacity=12, position=position, heads=2, head_dim=4,
                     transition_dim=4, threads=1)
    r = compare(args)
    assert r["max_abs_diff"] < 1e-5 and r["masked_exp_diff"] < 1e-5
    assert r["graph_ms"] > 0 and r["fused_ms"] > 0 and r["masked_exp_ms"] > 0


def test_bias_is_the_masks():
    past, fresh = masks(capacity=10, position=6, tokens=3, transition_dim=4)
    # TT's mask: cache slots below the position, never a value token (positions 3, 7, ... here);
    # new token j sees new token i <= j unless i is a value token (the second, at position 7)
    assert past.tolist() == [True, True, True, False, True, True, False, False, False, False]
    assert fresh.tolist() == [[True, False, False], [True, False, False], [True, False, True]]
    _, fused = inputs(1, 3, 10, 6, 2, 4, 4)
    bias = fused["bias"][0, 0]
    assert bias.shape == (3, 13)
    assert np.array_equal(np.isinf(bias[:, :10]), np.broadcast_to(~past, (3, 10)))
    assert np.array_equal(np.isinf(bias[:, 10:]), ~fresh)


def test_softmax_mode_prints_four_timings(capsys):
    from tt.attention_bench import main

    assert main(["--softmax", "--batch", "2", "--tokens", "3", "--capacity", "5", "--threads", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and all("[2, 2, 3, 8]" in l and l.endswith(" ms") for l in lines)
