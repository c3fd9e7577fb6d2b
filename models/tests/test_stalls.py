"""The stall rule on hand-made reward sequences and on records files."""

import json

import numpy as np

from data.stalls import records_rewards, stall_step, summarize


def test_running_then_flat_stalls_at_the_first_flat_block():
    r = np.concatenate([np.full(300, 5.0), np.full(700, -0.2)])
    assert stall_step(r) == 300


def test_running_to_the_end_does_not_stall_whatever_happened_before():
    assert stall_step(np.full(1000, 5.0)) is None
    # A slow start, or a stall it recovered from, followed by running to the end.
    assert stall_step(np.concatenate([np.full(100, 0.1), np.full(900, 5.0)])) is None
    assert stall_step(np.concatenate([np.full(300, 5.0), np.full(200, 0.0), np.full(500, 5.0)])) is None


def test_stuck_from_the_start_and_short_episodes():
    assert stall_step(np.full(1000, -0.2)) == 0
    assert stall_step(np.full(50, -0.2)) is None  # shorter than a block
    # A trailing partial block of under half a block is ignored.
    assert stall_step(np.concatenate([np.full(1000, -0.2), np.full(40, 5.0)])) == 0


def test_summary_counts_and_median():
    eps = [np.concatenate([np.full(200, 5.0), np.full(800, 0.0)]),
           np.concatenate([np.full(400, 5.0), np.full(600, 0.0)]),
           np.full(1000, 5.0)]
    s = summarize(eps)
    assert s == {"episodes": 3, "stalled": 2, "median_stall_step": 300.0}


def test_records_are_grouped_by_variant_and_filtered_by_dataset(tmp_path):
    rec = tmp_path / "records"
    rec.mkdir()
    lines = [
        {"run_id": "a", "dataset": "hc", "variant": "beam", "series": {"reward": [1.0] * 100}},
        {"run_id": "b", "dataset": "hc", "variant": "pbs", "series": {"reward": [2.0] * 100}},
        {"run_id": "c", "dataset": "hop", "variant": "beam", "series": {"reward": [3.0] * 100}},
        {"run_id": "d", "dataset": "hc", "variant": "beam", "series": {}},
    ]
    (rec / "x.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n{torn")
    got = records_rewards(tmp_path, "hc")
    assert sorted(got) == ["beam", "pbs"]
    assert len(got["beam"]) == 1 and got["beam"][0][0] == 1.0
