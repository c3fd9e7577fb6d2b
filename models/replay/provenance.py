"""Counts, per results directory, the records whose code can be identified.

A record's code is identified when its `provenance.commit` is a clean commit (`<sha>`) or a
commit with the hash of its changes (`<sha>-dirty-<12 hex>`), and its `versions.pbs_build`
names the commit the binary was built from (`<sha>`, or `<sha>-dirty-<12 hex>` with the hash of
the changes to its code; builds before that hash was recorded say a bare `<sha>-dirty`, which the
commit's hash then identifies when the binary was built in the config's checkout). Older records
carry `unknown`, a bare `<sha>-dirty` commit (changes not recorded) or no `pbs_build`.

Usage: python -m replay.provenance results/*/   (a Markdown table on stdout)
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

CLEAN = re.compile(r"^[0-9a-f]{40}$")
HASHED = re.compile(r"^[0-9a-f]{40}-dirty-[0-9a-f]{12}$")
BUILD = re.compile(r"^[0-9a-f]{40}(-dirty(-[0-9a-f]{12})?)?$")


def identified(record: dict) -> bool:
    """Whether the record names the exact code that made it."""
    prov = record.get("provenance", {})
    commit = prov.get("commit", "unknown")
    build = prov.get("versions", {}).get("pbs_build", "unknown")
    known_build = bool(BUILD.match(build))
    return bool(CLEAN.match(commit) or HASHED.match(commit)) and known_build


def counts(directory: Path) -> tuple[int, int]:
    """(records, identified records) of `directory/records/*.jsonl`."""
    total = ok = 0
    for path in sorted((directory / "records").glob("*.jsonl")):
        for line in path.read_text().splitlines():
            if line.strip():
                total += 1
                ok += identified(json.loads(line))
    return total, ok


def main(argv: list[str]) -> int:
    print("| results | records | code identified | unidentified |")
    print("|---|---:|---:|---:|")
    for d in map(Path, argv):
        total, ok = counts(d)
        print(f"| {d.as_posix().rstrip('/')} | {total} | {ok} | {total - ok} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
