"""Exit status 0 when a SAC run directory has reached a step budget (used by run_all.sh)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def run_finished(run: Path, steps: int) -> bool:
    """True when the run's manifest records a checkpoint at or past `steps`."""
    manifest = run / "manifest.json"
    if not manifest.is_file():
        return False
    m = json.loads(manifest.read_text())
    return int(m.get("checkpoint_step", 0)) >= steps and (run / "ckpt" / "state.pkl").is_file()


def main() -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--run", required=True)
    p.add_argument("--steps", type=int, required=True)
    a = p.parse_args()
    sys.exit(0 if run_finished(Path(a.run), a.steps) else 1)


if __name__ == "__main__":
    main()
