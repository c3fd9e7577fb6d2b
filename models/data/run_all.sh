#!/usr/bin/env bash
# Train the SAC behaviour policies and build the D4RL-recipe datasets for HalfCheetah, Hopper and
# Walker2d (Gymnasium v5), one process at a time. Idempotent and resumable: rerun it after a kill
# or in a later session and it continues from the last checkpoint and skips finished stages.
#
#   nohup nice -n 19 models/data/run_all.sh >/dev/null 2>&1 &
#
# Outputs go under <repo>/data/ (git-ignored): sac/<env>/ (checkpoints, snapshots, manifest),
# minari/ (datasets), logs/. Override the step budget with SAC_STEPS. Name environments as
# arguments to run only those (each environment has its own lock, so two can run side by side):
#
#   nohup nice -n 19 models/data/run_all.sh Walker2d-v5 >/dev/null 2>&1 &

# Everything lives in main() so bash has parsed the whole script before it runs: editing the file
# while a long run is in progress cannot change what that run does.
main() {
    set -euo pipefail
    local here repo py data steps
    here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
    repo="$(cd "$here/../.." && pwd)"
    py="${PBS_PYTHON:-$repo/.venv/bin/python}"
    data="$repo/data"
    steps="${SAC_STEPS:-300000}"
    mkdir -p "$data/logs" "$data/sac" "$data/minari"
    local envs=("$@")
    [ ${#envs[@]} -gt 0 ] || envs=(HalfCheetah-v5 Hopper-v5 Walker2d-v5)

    cd "$repo/models"
    local env fd=9
    for env in "${envs[@]}"; do
        fd=$((fd + 1))
        eval "exec $fd>\"\$data/logs/run_all.$env.lock\""
        if ! flock -n "$fd"; then
            echo "another run_all.sh holds $data/logs/run_all.$env.lock; exiting" >&2
            exit 1
        fi
    done
    echo "$(date -u +%FT%TZ) run_all start (pid $$, steps $steps, ${envs[*]})" >>"$data/logs/run_all.log"

    for env in "${envs[@]}"; do
        if "$py" -m data.stage_done --run "$data/sac/$env" --steps "$steps"; then
            echo "$(date -u +%FT%TZ) $env training already finished" >>"$data/logs/run_all.log"
        else
            echo "$(date -u +%FT%TZ) $env training (resumes if checkpointed)" >>"$data/logs/run_all.log"
            "$py" -m data.train_sac --env "$env" --steps "$steps" --out "$data/sac/$env" --seed 0 \
                >>"$data/logs/train_$env.log" 2>&1
        fi
        if [ -f "$here/build_dataset.py" ]; then
            local kind
            for kind in medium medium-replay expert medium-expert; do
                "$py" -m data.build_dataset --env "$env" --kind "$kind" --run "$data/sac/$env" \
                    --minari-root "$data/minari" --skip-existing \
                    >>"$data/logs/build_$env.log" 2>&1 ||
                    echo "$(date -u +%FT%TZ) $env $kind build failed (see build_$env.log)" \
                        >>"$data/logs/run_all.log"
            done
        fi
    done
    echo "$(date -u +%FT%TZ) run_all done" >>"$data/logs/run_all.log"
}

main "$@"
