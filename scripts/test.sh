#!/usr/bin/env bash
# Runs every test of the project: set-up (idempotent), formatting, lints, Rust tests, Python tests.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
scripts/setup.sh
export PATH="$root/.venv/bin:$PATH"

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "== cargo test"
cargo test --workspace --release
echo "== Slurm (single-node cluster; needs root)"
scripts/test-slurm.sh
echo "== pytest"
set +e
python -m pytest -q models
rc=$?
set -e
# pytest exits 5 when it collects no test; anything else non-zero is a failure.
if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then exit "$rc"; fi
