"""Renders a recorded episode as an animated GIF with MuJoCo's offscreen renderer.

The record's start state is set and its actions are stepped in Gymnasium (as `replay.verify`
does), drawing a frame every `--every` steps with the model's `track` camera, which follows the
body's centre of mass (Gymnasium's default view stays where the episode starts, and a running
cheetah leaves it within a few dozen steps). The renderer
needs an OpenGL context without a display: EGL by default (`MUJOCO_GL=egl`, Mesa's, which
`scripts/setup.sh` installs), or `MUJOCO_GL=osmesa`.

Usage: python -m replay.render RECORDS.jsonl OUT.gif [--run RUN_ID] [--every 4] [--size 200]
       python -m replay.render RESULTS_DIR OUT.gif --median --dataset LABEL --decoder NAME

`--median` picks the cell's median episode by return: of the records of that dataset row and
decoder entry, sorted by return (then run id), the one in the middle; of an even count, the
lower of the two middle ones.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from replay.verify import start  # noqa: E402


def find(records: Path, run: str | None) -> dict:
    """The record of `run` in the JSONL file `records` (the first record when `run` is None)."""
    with open(records) as f:
        for line in f:
            if not line.strip():
                continue
            r = json.loads(line)
            if run is None or r["run_id"] == run:
                return r
    raise KeyError(f"{records}: no record of run {run}")


def read_records(path: Path) -> list[dict]:
    """Every record of a JSONL file, or of a results directory's `records/*.jsonl`."""
    files = sorted((path / "records").glob("*.jsonl")) if path.is_dir() else [path]
    if not files:
        raise FileNotFoundError(f"{path}: no records/*.jsonl")
    out = []
    for f in files:
        with open(f) as lines:
            out.extend(json.loads(line) for line in lines if line.strip())
    return out


def median_record(records: list[dict], dataset: str, decoder: str) -> dict:
    """The median episode by return of the cell (`dataset`, `decoder`); of an even count, the
    lower middle one. Ties in return are ordered by run id, so the choice is reproducible."""
    cell = [r for r in records if r["dataset"] == dataset and r["decoder"] == decoder]
    if not cell:
        cells = sorted({(r["dataset"], r["decoder"]) for r in records})
        raise KeyError(f"no records of dataset {dataset!r} with decoder {decoder!r}; the records "
                       f"hold {', '.join(f'{d}/{k}' for d, k in cells)}")
    cell.sort(key=lambda r: (r["raw_return"], r["run_id"]))
    return cell[(len(cell) - 1) // 2]


def render_env(record: dict, size: int) -> gym.Env:
    """The record's environment, rendering `size` x `size` frames through the `track` camera."""
    return gym.make(record["env"], max_episode_steps=int(record["episode_length"]),
                    render_mode="rgb_array", width=size, height=size, camera_name="track",
                    disable_env_checker=True)


def frames(record: dict, every: int, size: int) -> list[np.ndarray]:
    """The episode's frames, one every `every` steps, the start state first."""
    rep = record.get("replay")
    if not rep:
        raise ValueError(f"run {record['run_id']}: the record holds no replay (made before "
                         "records kept their actions)")
    env = render_env(record, size)
    try:
        start(env, rep)
        out = [env.render()]
        for t, action in enumerate(rep["actions"]):
            _, _, terminated, truncated, _ = env.step(np.array(action, dtype=np.float64))
            if (t + 1) % every == 0 or terminated or truncated:
                out.append(env.render())
            if terminated or truncated:
                break
        return out
    finally:
        env.close()
        del env
        # Free the GL context now, while the EGL bindings are alive (at interpreter exit they
        # are torn down first and the context's finaliser fails noisily).
        gc.collect()


def write_gif(images: list[np.ndarray], path: Path, fps: float, colours: int = 64) -> None:
    """An animated GIF of `images` on one adaptive palette of `colours` colours."""
    pictures = [Image.fromarray(im) for im in images]
    palette = pictures[len(pictures) // 2].quantize(colours)
    quantized = [p.quantize(palette=palette, dither=Image.Dither.NONE) for p in pictures]
    quantized[0].save(path, save_all=True, append_images=quantized[1:], loop=0,
                      duration=int(1000 / fps), optimize=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", type=Path, help="a records/*.jsonl file (or, with --median, a "
                        "results directory)")
    parser.add_argument("out", type=Path, help="the GIF to write")
    parser.add_argument("--run", help="run id (default: the file's first record)")
    parser.add_argument("--median", action="store_true", help="the median episode by return of "
                        "the cell --dataset / --decoder")
    parser.add_argument("--dataset", help="with --median: the dataset row (env.dataset label)")
    parser.add_argument("--decoder", help="with --median: the decoder entry (decoder.name)")
    parser.add_argument("--every", type=int, default=4, help="steps per frame")
    parser.add_argument("--size", type=int, default=200, help="frame width and height, pixels")
    parser.add_argument("--fps", type=float, default=25.0)
    args = parser.parse_args(argv)
    if args.median:
        if args.run or not (args.dataset and args.decoder):
            parser.error("--median needs --dataset and --decoder, and no --run")
        record = median_record(read_records(args.records), args.dataset, args.decoder)
    elif args.dataset or args.decoder:
        parser.error("--dataset and --decoder select a cell only with --median")
    else:
        record = find(args.records, args.run)
    images = frames(record, args.every, args.size)
    write_gif(images, args.out, args.fps)
    print(f"{args.out}: run {record['run_id']} ({record['env']}, {record['decoder']}, seed "
          f"{record['seed']}, return {record['raw_return']:.1f}), {len(images)} frames, "
          f"{args.out.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
