"""One layer's cached attention, as the exported graphs compute it and as ONNX Runtime's fused op does.

The decode and extend graphs (`tt.model`) build a cached attention from standard operators: the
new tokens' scores against the cache and against themselves, TT's mask, one softmax over both,
two products with the values. ONNX Runtime's contrib `MultiHeadAttention` computes the same thing
in one kernel when it gets the cache as `past_key` / `past_value` and TT's mask as an additive
`attention_bias` (0 or -inf); it also returns the cache with the new positions appended
(`present_key` / `present_value`), which is a copy of the whole cache per call.

A third variant writes the graphs' softmax out so that no masked score reaches `exp`
(ONNX Runtime's softmax is many times slower on rows holding `-inf`). This times the three on
random inputs at the given shapes (best of 7 rounds of 20 calls), after checking that they agree
to float rounding:

    PYTHONPATH=models python -m tt.attention_bench --batch 128 --tokens 16 --capacity 79 \
        --position 48 --heads 2 --head-dim 32 --transition-dim 16 --threads 2

`--softmax` times ONNX Runtime's `Softmax` alone on the scores' shape, unmasked and with 40% of
every row masked (`-inf`, a finite -1e30, and -88, whose `exp` is subnormal).
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from .ort_profile import _session, ms_per_call


def masks(capacity: int, position: int, tokens: int, transition_dim: int):
    """TT's masks for `tokens` new tokens at `position`: cache slots [C] and new tokens [T, T]."""
    d = transition_dim
    slots = np.arange(capacity)
    past = (slots < position) & (slots % d != d - 1)
    new = np.arange(tokens)
    pos = new + position
    fresh = (new[None, :] <= new[:, None]) & (pos % d != d - 1)[None, :]
    return past, fresh


def export_graph_attention(path: Path, heads: int, head_dim: int, masked_exp: bool = False) -> None:
    """The graphs' formulation (`CausalSelfAttention.extend` after the projections) as ONNX.

    With `masked_exp` the softmax is written out so that no masked score reaches `exp`: the
    row maximum over the allowed columns, `exp` of the allowed scores (the maximum in the
    masked ones), times the mask, over its sum. The same function; other rounding.
    """
    import torch

    class Attention(torch.nn.Module):
        def forward(self, q, k, v, cache_k, cache_v, past, fresh):
            b, t, e = q.shape
            split = lambda x: x.view(b, t, heads, head_dim).transpose(1, 2)
            q, k, v = split(q), split(k), split(v)
            scale = 1.0 / math.sqrt(head_dim)
            att_past = (q @ cache_k.transpose(-2, -1)) * scale
            att_new = (q @ k.transpose(-2, -1)) * scale
            if masked_exp:
                scores = torch.cat([att_past, att_new], -1)
                allowed = torch.cat([past.view(1, -1).expand(t, -1), fresh], -1).view(1, 1, t, -1)
                top = scores.masked_fill(~allowed, float("-inf")).amax(-1, keepdim=True)
                weights = torch.exp(torch.where(allowed, scores, top) - top) * allowed.to(scores.dtype)
                att = weights / weights.sum(-1, keepdim=True)
            else:
                att_past = att_past.masked_fill(~past.view(1, 1, 1, -1), float("-inf"))
                att_new = att_new.masked_fill(~fresh.view(1, 1, t, t), float("-inf"))
                att = torch.softmax(torch.cat([att_past, att_new], -1), -1)
            cap = cache_k.shape[2]
            y = att[..., :cap] @ cache_v + att[..., cap:] @ v
            return y.transpose(1, 2).contiguous().view(b, t, e)

    e = heads * head_dim
    args = (torch.zeros(1, 2, e), torch.zeros(1, 2, e), torch.zeros(1, 2, e), torch.zeros(1, heads, 3, head_dim),
            torch.zeros(1, heads, 3, head_dim), torch.ones(3, dtype=torch.bool), torch.ones(2, 2, dtype=torch.bool))
    names = ["q", "k", "v", "cache_k", "cache_v", "past", "fresh"]
    dynamic = {"q": {0: "b", 1: "t"}, "k": {0: "b", 1: "t"}, "v": {0: "b", 1: "t"},
               "cache_k": {0: "b", 2: "c"}, "cache_v": {0: "b", 2: "c"}, "past": {0: "c"}, "fresh": {0: "t", 1: "t"}}
    torch.onnx.export(Attention(), args, str(path), input_names=names, output_names=["y"], dynamic_axes=dynamic,
                      dynamo=False)


def export_fused_attention(path: Path, heads: int) -> None:
    """ONNX Runtime's contrib MultiHeadAttention with the cache as past and TT's mask as bias."""
    import onnx
    from onnx import TensorProto, helper

    node = helper.make_node("MultiHeadAttention", ["q", "k", "v", "", "", "bias", "cache_k", "cache_v"],
                            ["y", "present_k", "present_v"], domain="com.microsoft", num_heads=heads)
    f = lambda name, shape: helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)
    graph = helper.make_graph(
        [node], "fused_attention",
        [f("q", ["b", "t", "e"]), f("k", ["b", "t", "e"]), f("v", ["b", "t", "e"]), f("bias", [1, 1, "t", "ct"]),
         f("cache_k", ["b", heads, "c", "hd"]), f("cache_v", ["b", heads, "c", "hd"])],
        [f("y", None), f("present_k", None), f("present_v", None)])
    model = helper.make_model(graph, ir_version=9,
                              opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("com.microsoft", 1)])
    onnx.save(model, str(path))


def inputs(batch: int, tokens: int, capacity: int, position: int, heads: int, head_dim: int, transition_dim: int,
           seed: int = 0):
    """Random projections and cache, TT's masks, and the same masks as one additive bias."""
    rng = np.random.default_rng(seed)
    e = heads * head_dim
    q, k, v = (rng.standard_normal((batch, tokens, e)).astype(np.float32) for _ in range(3))
    cache_k, cache_v = (rng.standard_normal((batch, heads, capacity, head_dim)).astype(np.float32) for _ in range(2))
    past, fresh = masks(capacity, position, tokens, transition_dim)
    bias = np.concatenate([np.broadcast_to(np.where(past, 0.0, -np.inf), (tokens, capacity)),
                           np.where(fresh, 0.0, -np.inf)], axis=1).astype(np.float32)[None, None]
    graph = dict(q=q, k=k, v=v, cache_k=cache_k, cache_v=cache_v, past=past, fresh=fresh)
    fused = dict(q=q, k=k, v=v, bias=bias, cache_k=cache_k, cache_v=cache_v)
    return graph, fused


def session(path: Path, threads: int):
    """A CPU session of `path` with `threads` intra-op threads (`tt.ort_profile`'s, unprofiled)."""
    return _session(path, threads, None)


def compare(args) -> dict:
    """Largest difference between the two and their milliseconds per call."""
    import warnings

    with tempfile.TemporaryDirectory() as tmp:
        g, m, f = (Path(tmp) / f"{n}.onnx" for n in ("graph", "masked_exp", "fused"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            export_graph_attention(g, args.heads, args.head_dim)
            export_graph_attention(m, args.heads, args.head_dim, masked_exp=True)
        export_fused_attention(f, args.heads)
        sg, sm, sf = (session(p, args.threads) for p in (g, m, f))
        fg, ff = inputs(args.batch, args.tokens, args.capacity, args.position, args.heads, args.head_dim,
                        args.transition_dim)
        y = sg.run(["y"], fg)[0]
        return {"max_abs_diff": float(np.abs(y - sf.run(["y"], ff)[0]).max()),
                "masked_exp_diff": float(np.abs(y - sm.run(["y"], fg)[0]).max()),
                "graph_ms": ms_per_call(sg, fg), "masked_exp_ms": ms_per_call(sm, fg),
                "fused_ms": ms_per_call(sf, ff)}


def softmax_ms(shape: tuple[int, ...], masked: float | None, threads: int, fraction: float = 0.4) -> float:
    """ONNX Runtime's `Softmax` (last axis) on random scores whose columns are `masked` in a
    `fraction` of every row (None: no mask), milliseconds per call."""
    import onnx
    from onnx import TensorProto, helper

    node = helper.make_node("Softmax", ["x"], ["y"], axis=-1)
    io = lambda name: helper.make_tensor_value_info(name, TensorProto.FLOAT, list(shape))
    graph = helper.make_graph([node], "softmax", [io("x")], [io("y")])
    model = helper.make_model(graph, ir_version=9, opset_imports=[helper.make_opsetid("", 17)])
    rng = np.random.default_rng(0)
    x = rng.standard_normal(shape).astype(np.float32)
    if masked is not None:
        x[..., rng.random(shape[-1]) < fraction] = masked
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "softmax.onnx"
        onnx.save(model, str(path))
        return ms_per_call(session(path, threads), {"x": x})


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--tokens", type=int, default=16, help="new tokens per row (1: a decode step)")
    p.add_argument("--capacity", type=int, default=79)
    p.add_argument("--position", type=int, default=48)
    p.add_argument("--heads", type=int, default=2)
    p.add_argument("--head-dim", type=int, default=32)
    p.add_argument("--transition-dim", type=int, default=16)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--softmax", action="store_true",
                   help="time ONNX Runtime's Softmax alone on the scores' shape, unmasked and masked")
    args = p.parse_args(argv)
    if args.softmax:
        shape = (args.batch, args.heads, args.tokens, args.capacity + args.tokens)
        for label, value in [("no mask", None), ("40% of each row -inf", float("-inf")),
                             ("40% of each row -1e30", -1e30), ("40% of each row -88", -88.0)]:
            print(f"Softmax {list(shape)}, {label}: {softmax_ms(shape, value, args.threads):.3f} ms")
        return 0
    r = compare(args)
    print(f"B={args.batch} T={args.tokens} C={args.capacity} H={args.heads} hd={args.head_dim}, {args.threads} threads: "
          f"graphs' attention {r['graph_ms']:.3f} ms, with the masked exp {r['masked_exp_ms']:.3f} ms, "
          f"MultiHeadAttention {r['fused_ms']:.3f} ms per call; largest differences {r['masked_exp_diff']:.2e}, "
          f"{r['max_abs_diff']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
