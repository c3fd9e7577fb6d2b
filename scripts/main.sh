#!/usr/bin/env bash
# The main job: set-up, then the shipped experiment.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
cargo run --release --quiet -- "${@:-toy}"
