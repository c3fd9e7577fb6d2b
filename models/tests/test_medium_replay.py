"""data.medium_replay: the stop schedule read from the committed manifests, and the comparison
that reports a rebuilt dataset's differences."""

import copy

from pathlib import Path

from data.medium_replay import build_command, committed_manifest, compare, stops


def test_stops_replay_the_recorded_resumes_before_the_medium_step():
    # Against the committed manifests: hopper's run was resumed at 90000 and 240000 and its
    # medium step is 290000; walker2d's resumes (260000, 270000) are at or past its medium step.
    assert stops(committed_manifest("Hopper-v5")) == [90000, 240000, 290000]
    assert stops(committed_manifest("Walker2d-v5")) == [260000]


def test_compare_names_each_difference():
    committed = committed_manifest("Hopper-v5")
    assert compare(copy.deepcopy(committed), committed) == []
    rebuilt = copy.deepcopy(committed)
    rebuilt["content_sha256"] = "0" * 64
    rebuilt["episodes"] += 1
    rebuilt["behaviour_policy"]["resume_cuts"] = [90000, 150000, 240000]
    diffs = compare(rebuilt, committed)
    assert [d.split(":")[0] for d in diffs] == ["episodes", "content_sha256", "resume_cuts"]
    assert "150000" in diffs[-1]


def test_a_rebuild_leaves_the_committed_records_alone():
    # A rebuild on another CPU is another dataset: the committed manifest and SAC run record
    # stay the reference it is compared with.
    cmd = build_command("Walker2d-v5", Path("run"), Path("root"))
    assert "--no-policy-dir" in cmd and "--policy-dir" not in cmd
