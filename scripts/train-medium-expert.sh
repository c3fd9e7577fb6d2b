#!/usr/bin/env bash
# Trains, calibrates and evaluates (held-out loss per token group, behaviour floor) the hopper
# and walker2d medium-expert models with the `xl` recipe (the cpu-long preset for 80 epochs, one
# thread), one after the other (or only those named: `scripts/train-medium-expert.sh walker2d`),
# niced. Resumable: rerun it after a kill and each run continues from its checkpoint; finished
# stages are skipped. Datasets: rebuild them first from the committed policies (docs/datasets.md).
#
#   nohup scripts/train-medium-expert.sh >/dev/null 2>&1 &
#   nohup scripts/train-medium-expert.sh hopper >/dev/null 2>&1 &    # two side by side

# Everything lives in main() so bash has parsed the whole script before it runs.
main() {
  set -euo pipefail
  local root py env ds out log medium
  root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
  cd "$root"
  export PYTHONPATH=models
  py=.venv/bin/python
  mkdir -p data/logs
  local envs=("$@")
  [ ${#envs[@]} -gt 0 ] || envs=(hopper walker2d)
  for env in "${envs[@]}"; do
    ds=data/minari/pbs/$env/medium-expert-v0
    out=models/$env-medium-expert-v5-xl
    log=data/logs/train-$env-medium-expert.log
    if [ ! -f "$out/state.pt" ]; then
      nice -n 19 $py -m tt.train --dataset "$ds" --out "$out" --config cpu-long --epochs 80 \
        --threads 1 --name "$env-medium-expert-v5-xl" >>"$log" 2>&1
    fi
    [ -f "$out/calibration.json" ] ||
      nice -n 19 $py -m tt.calibrate --model "$out" --dataset "$ds" >>"$log" 2>&1
    # The medium policy made the first episodes of medium-expert, the expert policy the rest;
    # counted in the medium dataset this medium-expert was built from (a rebuild on another CPU
    # can hold another number of episodes than the committed manifest: docs/datasets.md).
    medium=$("$py" -c "import json; print(json.load(open('data/minari/pbs/$env/medium-v0/manifest.json'))['episodes'])")
    [ -f "$out/heldout.json" ] ||
      nice -n 19 $py -m tt.heldout --model "$out" --dataset "$ds" --json "$out/heldout.json" \
        --behaviour-policy "models/policies/$env/medium.npz@0" \
        "models/policies/$env/expert.npz@$medium" >>"$log" 2>&1
  done
}
main "$@"
