#!/usr/bin/env bash
# One-time, idempotent set-up of everything the workspace needs, from the package registries only:
#   - Debian packages (cmake for OSQP's C build; Mesa's EGL for `pbs render`'s offscreen
#     MuJoCo renderer),
#   - a project-local Python environment (.venv) with the pinned wheels that carry MuJoCo and
#     ONNX Runtime, Gymnasium (the environments' reference and model XML files), PyTorch (training,
#     export and the reference side of the model tests),
#   - the qdldl C sources OSQP's CMake build needs (from the PyPI sdist; never committed),
#   - .cargo/config.toml so that plain `cargo build/test/bench` links and runs afterwards.
# Re-running it does nothing that is already done.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
log() { printf '[setup] %s\n' "$*" >&2; }

# --- Debian packages -------------------------------------------------------------------------
need_apt=()
command -v cmake >/dev/null 2>&1 || need_apt+=(cmake)
command -v pkg-config >/dev/null 2>&1 || need_apt+=(pkg-config)
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  log "installing Debian packages: ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

# --- Python environment ----------------------------------------------------------------------
venv="$root/.venv"
py="$venv/bin/python"
[ -x "$py" ] || { log "creating $venv"; python3 -m venv "$venv"; }
stamp="$venv/.requirements.sha256"
want=$(cat models/requirements*.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing pinned Python packages (first run downloads PyTorch, a few GB)"
  "$py" -m pip install -q --upgrade pip
  for req in models/requirements*.txt; do "$py" -m pip install -q -r "$req"; done
  echo "$want" > "$stamp"
fi
site=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')

# --- native libraries from the wheels --------------------------------------------------------
deps="$root/.deps"
mkdir -p "$deps/mujoco"
mj_lib="$site/mujoco/libmujoco.so.3.17.0"
ort_lib="$site/onnxruntime/capi/libonnxruntime.so.1.31.1"
assets="$site/gymnasium/envs/mujoco/assets"
for f in "$mj_lib" "$ort_lib" "$assets/half_cheetah.xml"; do
  [ -e "$f" ] || { echo "setup: expected $f after installing models/requirements.txt" >&2; exit 1; }
done
ln -sf "$mj_lib" "$deps/mujoco/libmujoco.so"
ln -sf "$mj_lib" "$deps/mujoco/libmujoco.so.3.17.0"

# --- qdldl sources for OSQP's offline build --------------------------------------------------
qdldl_sha=da2016d541c26cefc79bca4d8b5bebfa00f35db19704abb20efbd1c08df3b4c7
if [ ! -f "$deps/qdldl/CMakeLists.txt" ]; then
  log "fetching qdldl sources (PyPI sdist qdldl==0.1.9.post1)"
  tmp=$(mktemp -d)
  # The sdist straight from the PyPI index (pip download would try to build it), hash-checked.
  "$py" - "$tmp/qdldl.tar.gz" "$qdldl_sha" <<'PY'
import hashlib, re, sys, urllib.request
out, sha = sys.argv[1], sys.argv[2]
index = urllib.request.urlopen("https://pypi.org/simple/qdldl/", timeout=120).read().decode()
url = re.search(r'href="([^"#]*qdldl-0\.1\.9\.post1\.tar\.gz)', index).group(1)
data = urllib.request.urlopen(url, timeout=300).read()
if hashlib.sha256(data).hexdigest() != sha:
    sys.exit(f"qdldl sdist hash mismatch from {url}")
open(out, "wb").write(data)
PY
  tar -xzf "$tmp/qdldl.tar.gz" -C "$tmp"
  rm -rf "$deps/qdldl"
  cp -r "$tmp"/qdldl-0.1.9.post1/c/qdldl "$deps/qdldl"
  rm -rf "$tmp"
fi
# OSQP's CMake fetches qdldl with FetchContent; point it at the local copy instead.
cat > "$deps/osqp-toolchain.cmake" <<TC
set(FETCHCONTENT_SOURCE_DIR_QDLDL "$deps/qdldl" CACHE PATH "qdldl sources from PyPI" FORCE)
set(FETCHCONTENT_FULLY_DISCONNECTED ON CACHE BOOL "no downloads during the build" FORCE)
TC

# --- cargo configuration (absolute paths of this checkout; not committed) ---------------------
mkdir -p .cargo
cfg=$(cat <<CFG
# Written by scripts/setup.sh; re-run it after moving the checkout.
[env]
MUJOCO_DYNAMIC_LINK_DIR = "$deps/mujoco"
ORT_DYLIB_PATH = "$ort_lib"
PBS_GYM_ASSETS = "$assets"
PBS_PYTHON = "$py"
CMAKE_TOOLCHAIN_FILE = "$deps/osqp-toolchain.cmake"

[build]
rustflags = ["-C", "link-arg=-Wl,-rpath,$deps/mujoco"]
CFG
)
if [ "$(cat .cargo/config.toml 2>/dev/null)" != "$cfg" ]; then
  printf '%s\n' "$cfg" > .cargo/config.toml
  log "wrote .cargo/config.toml"
fi
log "ready"
