"""Which records name the code that made them: compared against the provenance rules of
docs/config-reference.md (a clean commit, or a commit with its changes' hash, and a build)."""

import json

from replay.provenance import counts, identified

SHA = "a" * 40


def rec(commit, build=SHA):
    versions = {} if build is None else {"pbs_build": build}
    return {"provenance": {"commit": commit, "versions": versions}}


def test_clean_and_hashed_commits_with_a_build_are_identified():
    assert identified(rec(SHA))
    assert identified(rec(SHA + "-dirty-0123456789ab", build=SHA + "-dirty"))
    assert identified(rec(SHA, build=SHA + "-dirty-0123456789ab"))


def test_unknown_bare_dirty_or_buildless_records_are_not():
    assert not identified(rec("unknown"))
    assert not identified(rec(SHA + "-dirty"))
    assert not identified(rec(SHA, build=None))
    assert not identified(rec(SHA, build="unknown"))
    assert not identified(rec(SHA, build=SHA + "-dirty-unknown"))


def test_counts_read_a_results_directory(tmp_path):
    (tmp_path / "records").mkdir()
    lines = [json.dumps(rec(SHA)), json.dumps(rec("unknown"))]
    (tmp_path / "records" / "a.jsonl").write_text("\n".join(lines) + "\n")
    assert counts(tmp_path) == (2, 1)
