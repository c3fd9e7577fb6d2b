#!/usr/bin/env bash
# The main job: set-up, then the quick experiment (beam search vs Portfolio Beam Search on the
# shipped HalfCheetah model, experiments/quick.toml) and its report: Table 1 and the plots.
# With arguments, runs `pbs ARGS...` instead (e.g. `scripts/main.sh toy`).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
# cargo run passes .cargo/config.toml's [env] (ONNX Runtime library, Gymnasium assets) to pbs.
pbs() { cargo run --release --quiet -- "$@"; }
if [ "$#" -gt 0 ]; then
    pbs "$@"
    exit
fi
model=models/halfcheetah-medium-v5-long
if [ ! -f "$model/model.json" ]; then
    echo "main.sh: the shipped model $model has no model.json: it has not been trained and" \
        "exported yet (models/README.md: python -m tt.train ... --out $model)" >&2
    exit 1
fi
pbs run experiments/quick.toml
pbs report runs/quick
