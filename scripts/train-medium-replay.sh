#!/usr/bin/env bash
# Rebuilds the hopper and walker2d medium-replay datasets (the SAC runs replayed with their
# recorded stops, then the content hash checked against the committed manifest:
# models/data/medium_replay.py), then trains, calibrates and evaluates their models with the
# `xl` recipe (the cpu-long preset for 80 epochs, one thread), one after the other (or only those
# named: `scripts/train-medium-replay.sh walker2d`), niced. Resumable: rerun it after a kill and
# each stage continues from its checkpoint; finished stages are skipped. The SAC stage takes
# about an hour of a core per environment, each model about two.
#
#   nohup scripts/train-medium-replay.sh >/dev/null 2>&1 &
#   nohup scripts/train-medium-replay.sh hopper >/dev/null 2>&1 &    # two side by side

# Everything lives in main() so bash has parsed the whole script before it runs.
main() {
  set -euo pipefail
  local root py env gym ds out log
  root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
  cd "$root"
  py=$root/.venv/bin/python
  mkdir -p data/logs
  local envs=("$@")
  [ ${#envs[@]} -gt 0 ] || envs=(hopper walker2d)
  for env in "${envs[@]}"; do
    case $env in
      hopper) gym=Hopper-v5 ;;
      walker2d) gym=Walker2d-v5 ;;
      *) echo "unknown environment $env (hopper or walker2d)" >&2; exit 2 ;;
    esac
    ds=data/minari/pbs/$env/medium-replay-v0
    out=models/$env-medium-replay-v5-xl
    log=data/logs/train-$env-medium-replay.log
    [ -f "$ds/manifest.json" ] ||
      (cd models && nice -n 19 "$py" -m data.medium_replay --env "$gym" --run "../data/sac/$gym" \
        --minari-root ../data/minari) >>"$log" 2>&1
    export PYTHONPATH=models
    if [ ! -f "$out/state.pt" ]; then
      nice -n 19 "$py" -m tt.train --dataset "$ds" --out "$out" --config cpu-long --epochs 80 \
        --threads 1 --name "$env-medium-replay-v5-xl" >>"$log" 2>&1
    fi
    [ -f "$out/calibration.json" ] ||
      nice -n 19 "$py" -m tt.calibrate --model "$out" --dataset "$ds" >>"$log" 2>&1
    [ -f "$out/heldout.json" ] ||
      nice -n 19 "$py" -m tt.heldout --model "$out" --dataset "$ds" --json "$out/heldout.json" \
        >>"$log" 2>&1
    unset PYTHONPATH
  done
}
main "$@"
