#!/usr/bin/env bash
# Tests the multi-machine path against a real single-node Slurm cluster (Debian's slurm-wlm
# and munge), brought up and torn down by the test itself. Needs root (apt and the daemons).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
if [ "$(id -u)" -ne 0 ]; then
    echo "test-slurm.sh: needs root (installs slurmctld slurmd slurm-client munge, runs the daemons)" >&2
    exit 1
fi
for tool in slurmctld slurmd sbatch munged mungekey; do
    if ! command -v "$tool" >/dev/null 2>&1; then
        echo "== installing Slurm and munge"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y slurmctld slurmd slurm-client munge >/dev/null \
            || { apt-get update >/dev/null && apt-get install -y slurmctld slurmd slurm-client munge >/dev/null; }
        break
    fi
done
echo "== Slurm job-array test"
cargo test --release -p experiments --test slurm -- --ignored
