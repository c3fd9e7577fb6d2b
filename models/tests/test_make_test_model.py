"""The test-model command the Rust tests call: files, determinism from the seed, argument errors."""

import json
import subprocess
import sys
from argparse import Namespace

import torch

from conftest import MODELS, SMALL
from tt.make_test_model import build


def run(*args):
    env = {"PYTHONPATH": str(MODELS), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "tt.make_test_model", *args], env=env, capture_output=True, text=True)


def test_cli_writes_a_model_equal_to_the_seeded_build(tmp_path):
    out = tmp_path / "m"
    r = run("--out", str(out), "--observation-dim", "3", "--action-dim", "2", "--vocab", "10", "--layers", "2",
            "--heads", "2", "--embd", "32", "--seed", "0")
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} >= {"model.json", "prefill.onnx", "decode.onnx", "extend.onnx", "state.pt"}
    meta = json.loads((out / "model.json").read_text())
    assert meta["format_version"] == 4 and sorted(meta["graphs"]) == ["decode", "extend", "prefill"]
    assert meta["block_size"] == 69 and meta["vocab_size"] == 10 and len(meta["bin_edges"]) == 7
    saved = torch.load(out / "state.pt", weights_only=False)["state_dict"]
    again = build(Namespace(**SMALL)).state_dict()  # another process, same seed
    assert saved.keys() == again.keys() and all(torch.equal(saved[k], again[k]) for k in saved)
    other = build(Namespace(**dict(SMALL, seed=1))).state_dict()
    assert not torch.equal(saved["head.weight"], other["head.weight"])


def test_cli_rejects_bad_sizes(tmp_path):
    r = run("--out", str(tmp_path), "--observation-dim", "3", "--action-dim", "2", "--embd", "30", "--heads", "4")
    assert r.returncode == 2 and "divisible" in r.stderr
    r = run("--out", str(tmp_path), "--observation-dim", "0", "--action-dim", "2")
    assert r.returncode == 2 and "observation-dim" in r.stderr
