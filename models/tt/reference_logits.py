"""PyTorch reference logits for token windows, for checking other implementations against.

    PYTHONPATH=models python -m tt.reference_logits --model DIR --input IN.json --output OUT.json

IN.json: {"windows": [[tok, ...], ...]}, each window raw tokens (0..V, V = stop) starting at an
s^0 token, 1..block_size long. OUT.json: {"logits": [[[V+1 floats] per position] per window]},
from the full-window float32 forward of DIR/state.pt (no cache).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from .export import load_state


class InputError(ValueError):
    """The windows file is malformed or a token/length is out of range for the model."""


def check_windows(obj, vocab: int, block: int) -> list[list[int]]:
    if not isinstance(obj, dict) or not isinstance(obj.get("windows"), list):
        raise InputError('input must be a JSON object {"windows": [[tok, ...], ...]}')
    windows = obj["windows"]
    for i, w in enumerate(windows):
        if not isinstance(w, list) or not w:
            raise InputError(f"window {i} must be a non-empty list of tokens")
        if len(w) > block:
            raise InputError(f"window {i} has {len(w)} tokens, more than the block size {block}")
        for j, tok in enumerate(w):
            if not isinstance(tok, int) or isinstance(tok, bool) or not 0 <= tok <= vocab:
                raise InputError(f"window {i} position {j}: token {tok!r} is not an integer in 0..{vocab}")
    return windows


def reference_logits(model, windows: list[list[int]]) -> list:
    out = []
    with torch.no_grad():
        for w in windows:
            logits = model(torch.tensor([w], dtype=torch.int64))[0]
            out.append(logits.to(torch.float32).tolist())
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="directory holding state.pt")
    p.add_argument("--input", type=Path, required=True)
    p.add_argument("--output", type=Path, required=True)
    args = p.parse_args(argv)
    state = args.model / "state.pt"
    if not state.is_file():
        p.error(f"{state} not found (make it with tt.make_test_model or tt.train)")
    model = load_state(state)
    try:
        windows = check_windows(json.loads(args.input.read_text()), model.cfg.vocab_size, model.cfg.block_size)
    except (InputError, json.JSONDecodeError) as e:
        print(f"reference_logits: bad input {args.input}: {e}", file=sys.stderr)
        return 2
    args.output.write_text(json.dumps({"logits": reference_logits(model, windows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
