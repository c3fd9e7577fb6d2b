"""The GPT's parameters and mask against TT's published layout (trajectory-transformer.md)."""

import numpy as np
import torch

from tt.model import GPT, GPTConfig


def tt_expected_shapes(k, m, v, layers, e, block):
    d = k + m + 2
    shapes = {"tok_emb.weight": (v * d + 1, e), "pos_emb": (1, block, e)}
    for i in range(layers):
        b = f"blocks.{i}."
        for ln in ("ln1", "ln2"):
            shapes[b + ln + ".weight"] = (e,)
            shapes[b + ln + ".bias"] = (e,)
        for lin in ("key", "query", "value", "proj"):
            shapes[b + f"attn.{lin}.weight"] = (e, e)
            shapes[b + f"attn.{lin}.bias"] = (e,)
        shapes[b + "attn.mask"] = (1, 1, block, block)
        shapes[b + "mlp.0.weight"] = (4 * e, e)
        shapes[b + "mlp.0.bias"] = (4 * e,)
        shapes[b + "mlp.2.weight"] = (e, 4 * e)
        shapes[b + "mlp.2.bias"] = (e,)
    shapes["ln_f.weight"] = (e,)
    shapes["ln_f.bias"] = (e,)
    shapes["head.weight"] = (d, v + 1, e)
    return shapes


def test_state_dict_keys_and_shapes_equal_tt():
    model = GPT(GPTConfig(vocab_size=100, observation_dim=17, action_dim=6, block_size=249))
    got = {k: tuple(t.shape) for k, t in model.state_dict().items()}
    assert got == tt_expected_shapes(17, 6, 100, 4, 128, 249)


def test_value_token_mask():
    d, block = 7, 69
    mask = GPT(GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=block, n_layer=1)).blocks[
        0
    ].attn.mask[0, 0]
    for i in range(block):
        for j in range(block):
            allowed = j <= i and j % d != d - 1
            assert bool(mask[i, j]) == allowed, (i, j)


def test_value_tokens_are_invisible_to_later_positions():
    """Changing a value token changes no logits except the one predicted from it."""
    torch.manual_seed(0)
    model = GPT(GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=69, n_layer=2)).eval()
    tokens = torch.randint(0, 10, (1, 30))
    other = tokens.clone()
    other[0, 6] = (tokens[0, 6] + 3) % 10  # position 6 is the first value token (D = 7)
    with torch.no_grad():
        a, b = model(tokens), model(other)
    diff = (a - b).abs().amax(-1)[0]
    assert diff[6] > 1e-4  # its own input embedding differs
    assert torch.all(diff[np.r_[0:6, 7:30]] == 0)


def test_offsets_and_stop_token():
    model = GPT(GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=69, n_layer=1))
    raw = torch.tensor([[0, 9, 10, 1, 2, 3, 4, 5, 10]])
    expect = [0, 19, 70, 31, 42, 53, 64, 5, 70]
    assert model.offset_tokens(raw).tolist() == [expect]


def test_fused_training_attention_matches_the_explicit_path():
    """With attention dropout 0, training mode runs torch's scaled_dot_product_attention; with
    every dropout at 0 its logits and gradients must equal the explicit masked-softmax path that
    evaluation and the ONNX export use (TT's attention)."""
    torch.manual_seed(0)
    cfg = GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=69, n_layer=2,
                    embd_pdrop=0.0, resid_pdrop=0.0, attn_pdrop=0.0)
    model = GPT(cfg)
    tokens = torch.randint(0, 10, (3, 40))
    grads = []
    for train in (True, False):
        model.train(train)
        model.zero_grad()
        logits = model(tokens)
        logits.square().mean().backward()
        grads.append((logits.detach(), model.blocks[0].attn.query.weight.grad.clone()))
    (fused, g_fused), (explicit, g_explicit) = grads
    assert torch.allclose(fused, explicit, atol=1e-5, rtol=1e-5)
    assert torch.allclose(g_fused, g_explicit, atol=1e-6, rtol=1e-4)


def test_attention_dropout_keeps_the_explicit_path():
    """TT's settings (attention dropout 0.1) train through the explicit path, so the random
    stream, and with it a `cpu`-preset run, is what it was before the fused path existed."""
    cfg = GPTConfig(vocab_size=10, observation_dim=3, action_dim=2, block_size=69, n_layer=1)
    model = GPT(cfg).train()
    calls = []
    orig = torch.nn.functional.scaled_dot_product_attention
    try:
        torch.nn.functional.scaled_dot_product_attention = lambda *a, **k: calls.append(1) or orig(*a, **k)
        model(torch.randint(0, 10, (2, 20)))
    finally:
        torch.nn.functional.scaled_dot_product_attention = orig
    assert calls == []
