"""Rebuild a committed medium-replay dataset: replay the SAC run with its stops, then check the hash.

A medium-replay dataset is the SAC replay buffer up to the medium snapshot's step. A resumed SAC
run reseeds its environment at the resume step (`data.train_sac`), so the buffer depends on
where the original run stopped and resumed: its manifest (`models/policies/<env>/
medium-replay.dataset.json`) records those points as `resume_cuts`. This script trains the SAC
run to each recorded cut in turn, each stop a separate process that resumes from the last
checkpoint, as the original run did, then to the medium step, builds the dataset, and compares
its content hash with the committed manifest. A difference is reported, never hidden: the
dataset is still built, and the report says what differs.

Idempotent: rerun it after a kill. A kill that lands between two of the recorded stops adds a
resume the original did not have; the report then names the extra cut and the hash will differ.

Run from `models/`:

    python -m data.medium_replay --env Hopper-v5 --run ../data/sac/Hopper-v5 \
        --minari-root ../data/minari
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from pathlib import Path

from data.build_dataset import POLICY_DIR, dataset_id
from data.envs import family

log = logging.getLogger("medium_replay")


def committed_manifest(env_id: str, policy_dir: Path = POLICY_DIR) -> dict:
    """The committed manifest of the environment's medium-replay dataset."""
    return json.loads((policy_dir / family(env_id) / "medium-replay.dataset.json").read_text())


def stops(manifest: dict) -> list[int]:
    """The SAC steps to train to, in order: every recorded resume before the medium step, then it."""
    upto = int(manifest["behaviour_policy"]["sac_replay_up_to_step"])
    cuts = sorted(int(c) for c in manifest["behaviour_policy"].get("resume_cuts", []) if int(c) < upto)
    return [*cuts, upto]


def checkpoint_step(run: Path) -> int:
    """The step of the run's last checkpoint (0 when it has none)."""
    path = run / "manifest.json"
    if not path.is_file() or not (run / "ckpt" / "state.pkl").is_file():
        return 0
    return int(json.loads(path.read_text()).get("checkpoint_step", 0))


def build_command(env_id: str, run: Path, minari_root: Path) -> list[str]:
    """The dataset build. `--no-policy-dir`: the committed manifest and SAC run record are the
    reference a rebuild is compared with, so a rebuild never writes over them (its own manifest
    is the dataset directory's `manifest.json`)."""
    return [sys.executable, "-m", "data.build_dataset", "--env", env_id, "--kind", "medium-replay",
            "--run", str(run), "--minari-root", str(minari_root), "--skip-existing", "--no-policy-dir"]


def compare(built: dict, committed: dict) -> list[str]:
    """What differs between a rebuilt dataset's manifest and the committed one (empty: identical)."""
    diffs = []
    for key in ("transitions", "episodes", "content_sha256"):
        if built.get(key) != committed.get(key):
            diffs.append(f"{key}: rebuilt {built.get(key)}, committed {committed.get(key)}")
    cuts = (built["behaviour_policy"].get("resume_cuts", []), committed["behaviour_policy"].get("resume_cuts", []))
    if cuts[0] != cuts[1]:
        diffs.append(f"resume_cuts: rebuilt {cuts[0]}, committed {cuts[1]}")
    return diffs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="Gymnasium id, e.g. Hopper-v5")
    p.add_argument("--run", type=Path, required=True, help="the SAC run directory (made or resumed here)")
    p.add_argument("--minari-root", type=Path, required=True)
    p.add_argument("--manifest", type=Path, help="replay the stops of this dataset manifest instead of "
                   "the committed one, e.g. a rebuild's under policies/<env>/rebuilt/")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    committed = json.loads(args.manifest.read_text()) if args.manifest else committed_manifest(args.env)
    for stop in stops(committed):
        if checkpoint_step(args.run) >= stop:
            continue
        log.info("%s: SAC to step %d (resuming from %d)", args.env, stop, checkpoint_step(args.run))
        subprocess.run([sys.executable, "-m", "data.train_sac", "--env", args.env, "--steps", str(stop),
                        "--out", str(args.run), "--seed", str(committed["behaviour_policy"]["sac_config"]["seed"])],
                       check=True)
    subprocess.run(build_command(args.env, args.run, args.minari_root), check=True)
    built = json.loads((args.minari_root / dataset_id(args.env, "medium-replay") / "manifest.json").read_text())
    diffs = compare(built, committed)
    if diffs:
        log.warning("%s medium-replay differs from the committed manifest: %s", args.env, "; ".join(diffs))
    else:
        log.info("%s medium-replay matches the committed manifest (content sha256 %s)", args.env,
                 built["content_sha256"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
