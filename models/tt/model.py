"""The Trajectory Transformer GPT, layer for layer and key for key as in TT's original repository.

Two forward paths share the weights:
  * `forward` is TT's own full-window pass (pad to whole transitions, per-dimension head), used
    for training and as the reference the exported graphs are checked against;
  * `prefill` / `decode` / `extend` are the cached path the ONNX export traces: the prefill
    returns every layer's keys and values, the decode step reads a fixed-capacity cache and
    returns only the new token's keys and values, and the extend step does the same for T new
    tokens per row at once (a chunked prefill against a past cache).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class GPTConfig:
    """Sizes and loss weights; field names follow TT's `model_config` so a converted config maps 1:1."""

    vocab_size: int  # V: bins per dimension (the stop token is V)
    observation_dim: int  # K
    action_dim: int  # M
    block_size: int  # 10 * D - 1 in TT
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 128
    embd_pdrop: float = 0.1
    resid_pdrop: float = 0.1
    attn_pdrop: float = 0.1
    action_weight: float = 5.0
    reward_weight: float = 1.0
    value_weight: float = 1.0

    @property
    def transition_dim(self) -> int:
        """D = K + M + 2 (reward and value tokens close every transition)."""
        return self.observation_dim + self.action_dim + 2

    def to_dict(self) -> dict:
        return asdict(self)


def value_token_mask(block_size: int, transition_dim: int) -> torch.Tensor:
    """TT's attention mask: causal, and no position attends to a value token (itself included)."""
    mask = torch.tril(torch.ones(block_size, block_size))
    mask[:, transition_dim - 1 :: transition_dim] = 0
    return mask.view(1, 1, block_size, block_size)


class EinLinear(nn.Module):
    """One bias-free linear map per position-in-transition (TT's `EinLinear`, weight [D, out, in])."""

    def __init__(self, n_models: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_models, out_features, in_features))
        for i in range(n_models):
            nn.init.kaiming_uniform_(self.weight[i], a=math.sqrt(5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: [B, n_models, in] -> [B, n_models, out]
        return torch.einsum("eoi,bei->beo", self.weight, x)


class CausalSelfAttention(nn.Module):
    def __init__(self, cfg: GPTConfig):
        super().__init__()
        e = cfg.n_embd
        self.key = nn.Linear(e, e)
        self.query = nn.Linear(e, e)
        self.value = nn.Linear(e, e)
        self.attn_drop = nn.Dropout(cfg.attn_pdrop)
        self.resid_drop = nn.Dropout(cfg.resid_pdrop)
        self.proj = nn.Linear(e, e)
        self.register_buffer("mask", value_token_mask(cfg.block_size, cfg.transition_dim))
        self.n_head = cfg.n_head

    def _heads(self, lin: nn.Linear, x: torch.Tensor) -> torch.Tensor:
        b, t, c = x.shape
        return lin(x).view(b, t, self.n_head, c // self.n_head).transpose(1, 2)

    def forward(self, x: torch.Tensor):
        """Full-window attention; also returns keys and values [B, H, T, hd] for the cache."""
        b, t, c = x.shape
        k, q, v = self._heads(self.key, x), self._heads(self.query, x), self._heads(self.value, x)
        if self.training and self.attn_drop.p == 0.0:
            # Without attention dropout, training uses PyTorch's fused kernel for the same
            # attention (1.5 times as fast per training step on one CPU core). The explicit path below stays for
            # evaluation, the ONNX trace, and dropout (so TT's settings train exactly as before).
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=self.mask[:, :, :t, :t] != 0)
            y = y.transpose(1, 2).contiguous().view(b, t, c)
            return self.resid_drop(self.proj(y)), k, v
        att = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(k.size(-1)))
        att = att.masked_fill(self.mask[:, :, :t, :t] == 0, float("-inf"))
        att = self.attn_drop(F.softmax(att, dim=-1))
        y = (att @ v).transpose(1, 2).contiguous().view(b, t, c)
        return self.resid_drop(self.proj(y)), k, v

    def step(self, x, past_allowed, self_allowed, cache_k, cache_v):
        """One new token per row against a fixed-capacity cache, without writing it.

        x: [B, 1, E]; past_allowed: [C] bool (cache slots below `position` it may attend to);
        self_allowed: [1] bool (false at value positions); cache_k/v: [B, H, C, hd].
        The token's own key/value enter the softmax as one extra column, so the cache is only
        read here; the caller writes the new slot into its own buffers (memory traffic is what a
        decode step costs). Returns (y [B, 1, E], k, v [B, H, 1, hd]).
        """
        b, _, c = x.shape
        k, q, v = self._heads(self.key, x), self._heads(self.query, x), self._heads(self.value, x)
        scale = 1.0 / math.sqrt(k.size(-1))
        att_past = (q @ cache_k.transpose(-2, -1)) * scale  # [B, H, 1, C]
        att_past = att_past.masked_fill(~past_allowed.view(1, 1, 1, -1), float("-inf"))
        att_self = (q * k).sum(-1, keepdim=True) * scale  # [B, H, 1, 1]
        att_self = att_self.masked_fill(~self_allowed.view(1, 1, 1, 1), float("-inf"))
        att = F.softmax(torch.cat([att_past, att_self], dim=-1), dim=-1)
        cap = cache_k.shape[2]
        y = att[..., :cap] @ cache_v + att[..., cap:] * v
        y = y.transpose(1, 2).contiguous().view(b, 1, c)
        return self.proj(y), k, v

    def extend(self, x, past_allowed, new_allowed, cache_k, cache_v):
        """T new tokens per row against a fixed-capacity cache, without writing it.

        x: [B, T, E]; past_allowed: [C] bool (cache slots every new token may attend to);
        new_allowed: [T, T] bool (new token j may attend to new token i: i <= j, not a value
        position); cache_k/v: [B, H, C, hd]. As in `step`, the new tokens' scores are T columns
        next to the C cache scores, so the cache is only read. Returns (y [B, T, E], k, v
        [B, H, T, hd]).
        """
        b, t, c = x.shape
        k, q, v = self._heads(self.key, x), self._heads(self.query, x), self._heads(self.value, x)
        scale = 1.0 / math.sqrt(k.size(-1))
        att_past = (q @ cache_k.transpose(-2, -1)) * scale  # [B, H, T, C]
        att_past = att_past.masked_fill(~past_allowed.view(1, 1, 1, -1), float("-inf"))
        att_new = (q @ k.transpose(-2, -1)) * scale  # [B, H, T, T]
        att_new = att_new.masked_fill(~new_allowed.view(1, 1, t, t), float("-inf"))
        att = F.softmax(torch.cat([att_past, att_new], dim=-1), dim=-1)
        cap = cache_k.shape[2]
        y = att[..., :cap] @ cache_v + att[..., cap:] @ v
        y = y.transpose(1, 2).contiguous().view(b, t, c)
        return self.proj(y), k, v


class Block(nn.Module):
    def __init__(self, cfg: GPTConfig):
        super().__init__()
        self.ln1 = nn.LayerNorm(cfg.n_embd)
        self.ln2 = nn.LayerNorm(cfg.n_embd)
        self.attn = CausalSelfAttention(cfg)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.n_embd, 4 * cfg.n_embd),
            nn.GELU(),
            nn.Linear(4 * cfg.n_embd, cfg.n_embd),
            nn.Dropout(cfg.resid_pdrop),
        )

    def forward(self, x):
        y, k, v = self.attn(self.ln1(x))
        x = x + y
        return x + self.mlp(self.ln2(x)), k, v

    def step(self, x, past_allowed, self_allowed, cache_k, cache_v):
        y, k, v = self.attn.step(self.ln1(x), past_allowed, self_allowed, cache_k, cache_v)
        x = x + y
        return x + self.mlp(self.ln2(x)), k, v

    def extend(self, x, past_allowed, new_allowed, cache_k, cache_v):
        y, k, v = self.attn.extend(self.ln1(x), past_allowed, new_allowed, cache_k, cache_v)
        x = x + y
        return x + self.mlp(self.ln2(x)), k, v


class GPT(nn.Module):
    """TT's GPT. Takes raw tokens (0..V-1 per dimension, V = stop) and offsets them itself."""

    def __init__(self, cfg: GPTConfig):
        super().__init__()
        self.cfg = cfg
        self.vocab_size = cfg.vocab_size
        self.transition_dim = cfg.transition_dim
        self.stop_token = cfg.vocab_size * cfg.transition_dim
        self.tok_emb = nn.Embedding(self.stop_token + 1, cfg.n_embd)
        self.pos_emb = nn.Parameter(torch.zeros(1, cfg.block_size, cfg.n_embd))
        self.drop = nn.Dropout(cfg.embd_pdrop)
        self.blocks = nn.Sequential(*[Block(cfg) for _ in range(cfg.n_layer)])
        self.ln_f = nn.LayerNorm(cfg.n_embd)
        self.head = EinLinear(cfg.transition_dim, cfg.n_embd, cfg.vocab_size + 1)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module):
        # TT's minGPT init: N(0, 0.02) for Linear and Embedding, zero bias, unit LayerNorm.
        if isinstance(module, (nn.Linear, nn.Embedding)):
            module.weight.data.normal_(mean=0.0, std=0.02)
            if isinstance(module, nn.Linear) and module.bias is not None:
                module.bias.data.zero_()
        elif isinstance(module, nn.LayerNorm):
            module.bias.data.zero_()
            module.weight.data.fill_(1.0)

    def offset_tokens(self, idx: torch.Tensor, start: torch.Tensor | int = 0) -> torch.Tensor:
        """Raw token at window position i -> k + (i mod D) * V; stop -> V * D."""
        t = idx.shape[1]
        pos = torch.arange(t, device=idx.device) + start
        offset_idx = idx + (pos % self.transition_dim) * self.vocab_size
        return torch.where(idx == self.vocab_size, torch.full_like(idx, self.stop_token), offset_idx)

    def forward(self, idx: torch.Tensor) -> torch.Tensor:
        """TT's full-window forward: logits [B, T, V+1] for raw tokens [B, T]."""
        b, t = idx.shape
        if t > self.cfg.block_size:
            raise ValueError(f"window of {t} tokens exceeds block size {self.cfg.block_size}")
        x = self.drop(self.tok_emb(self.offset_tokens(idx)) + self.pos_emb[:, :t, :])
        for block in self.blocks:
            x, _, _ = block(x)
        x = self.ln_f(x)
        # pad to whole transitions so each row of D embeddings meets the D head matrices
        n_pad = (self.transition_dim - t % self.transition_dim) % self.transition_dim
        x = torch.cat([x, x.new_zeros(b, n_pad, x.shape[-1])], dim=1)
        logits = self.head(x.view(-1, self.transition_dim, x.shape[-1]))
        return logits.reshape(b, t + n_pad, self.vocab_size + 1)[:, :t]

    def loss(self, x, y, mask):
        """TT's weighted, masked token cross-entropy (targets y are x shifted by one)."""
        logits = self.forward(x)
        b, t = x.shape
        loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), y.reshape(-1), reduction="none")
        weights = self.token_weights(t, start=1, device=x.device)
        loss = loss.view(b, t) * weights
        return (loss * mask).mean()

    def token_weights(self, t: int, start: int = 0, device=None) -> torch.Tensor:
        """Per-position loss weight of the dimension at window position start..start+t-1."""
        c = self.cfg
        per_dim = torch.cat(
            [
                torch.ones(c.observation_dim),
                torch.full((c.action_dim,), c.action_weight),
                torch.tensor([c.reward_weight, c.value_weight]),
            ]
        ).to(device)
        pos = torch.arange(start, start + t, device=device)
        return per_dim[pos % self.transition_dim]

    # ---- cached path (traced by the ONNX export; dropout is off in eval mode) ----

    def prefill(self, idx: torch.Tensor):
        """Logits [B, T, V+1] plus keys and values [L, B, H, T, hd] of every layer."""
        b, t = idx.shape
        x = self.tok_emb(self.offset_tokens(idx)) + self.pos_emb[:, :t, :]
        keys, values = [], []
        for block in self.blocks:
            x, k, v = block(x)
            keys.append(k)
            values.append(v)
        x = self.ln_f(x)
        w = self.head.weight[torch.arange(t, device=idx.device) % self.transition_dim]  # [T, V+1, E]
        logits = torch.einsum("bte,tve->btv", x, w)
        return logits, torch.stack(keys), torch.stack(values)

    def decode(self, token, position, cache_keys, cache_values):
        """One token per row at window position `position` ([1] int64) against the cache.

        cache_keys / cache_values: one [B, H, C, hd] tensor per layer, only read. Returns the
        logits [B, V+1] and the new token's keys and values [L, B, H, 1, hd]; the caller writes
        them into its cache at slot `position`, so no step ever copies a whole cache.
        """
        d = self.transition_dim
        cap = cache_keys[0].shape[2]
        x = self.tok_emb(self.offset_tokens(token, position)) + self.pos_emb[:, position, :]
        slots = torch.arange(cap, device=token.device)
        past_allowed = (slots < position) & (slots % d != d - 1)
        self_allowed = position % d != d - 1
        new_k, new_v = [], []
        for i, block in enumerate(self.blocks):
            x, k, v = block.step(x, past_allowed, self_allowed, cache_keys[i], cache_values[i])
            new_k.append(k)
            new_v.append(v)
        x = self.ln_f(x)  # [B, 1, E]
        w = self.head.weight[position % d]  # [1, V+1, E]
        logits = torch.einsum("be,ve->bv", x[:, 0, :], w[0])
        return logits, torch.stack(new_k), torch.stack(new_v)

    def extend(self, tokens, position, cache_keys, cache_values):
        """T new tokens per row at window positions `position .. position+T-1` against the cache.

        tokens: [B, T]; position: [1] int64, the window position of `tokens[:, 0]`;
        cache_keys / cache_values: one [B, H, C, hd] tensor per layer (C >= position + T), only
        read; slots at and above `position` are ignored. Returns the logits [B, T, V+1] after
        each new token and the new tokens' keys and values [L, B, H, T, hd]; the caller writes
        them into its cache at slots `position .. position+T-1`.
        """
        d = self.transition_dim
        t = tokens.shape[1]
        cap = cache_keys[0].shape[2]
        new = torch.arange(t, device=tokens.device)
        pos = new + position  # [T] window positions of the new tokens
        x = self.tok_emb(self.offset_tokens(tokens, position)) + self.pos_emb[:, pos, :]
        slots = torch.arange(cap, device=tokens.device)
        past_allowed = (slots < position) & (slots % d != d - 1)  # [C]
        new_allowed = (new.view(1, t) <= new.view(t, 1)) & (pos % d != d - 1).view(1, t)  # [T, T]
        new_k, new_v = [], []
        for i, block in enumerate(self.blocks):
            x, k, v = block.extend(x, past_allowed, new_allowed, cache_keys[i], cache_values[i])
            new_k.append(k)
            new_v.append(v)
        x = self.ln_f(x)  # [B, T, E]
        w = self.head.weight[pos % d]  # [T, V+1, E]
        logits = torch.einsum("bte,tve->btv", x, w)
        return logits, torch.stack(new_k), torch.stack(new_v)
