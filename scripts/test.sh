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
echo "== cargo doc (public docs build without warnings, e.g. no links to private items)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
echo "== cargo test"
cargo test --workspace --release
echo "== examples/stochastic-beam (a decoder in its own crate: fmt, clippy, tests, ci.toml played and reported)"
(
    sbs=examples/stochastic-beam/Cargo.toml
    # Its own workspace and lock file, the root's compiled crates.
    export CARGO_TARGET_DIR="$root/target"
    cargo fmt --manifest-path "$sbs" -- --check
    cargo clippy --manifest-path "$sbs" --all-targets -- -D warnings
    cargo build --release --manifest-path "$sbs"
    cargo test --release --manifest-path "$sbs"
    # A fresh output directory, so every run is played (a kept one would be skipped as done).
    rm -rf "$root/runs/stochastic-beam-ci"
    cargo run --release --manifest-path "$sbs" -- run examples/stochastic-beam/ci.toml
    cargo run --release --manifest-path "$sbs" -- report "$root/runs/stochastic-beam-ci"
)
echo "== pbs verify (the committed sample's episodes replayed in Gymnasium, bit for bit)"
cargo run --release -- verify results/verify-sample
echo "== Slurm (single-node cluster; needs root)"
scripts/test-slurm.sh
echo "== pytest"
set +e
python -m pytest -q models
rc=$?
set -e
# pytest exits 5 when it collects no test; anything else non-zero is a failure.
if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then exit "$rc"; fi
