#!/usr/bin/env bash
# One-command setup: virtual environment, package, Vulkan driver, assets.
#
#   bash scripts/setup.sh          # set up (safe to run again: it changes only what is missing)
#   bash scripts/setup.sh --demo   # ... then run the main job on a small default (see README)
#   bash scripts/setup.sh --test   # ... then run the test suite
#
# Environment: PYTHON picks the interpreter for a new .venv (default: python3).
set -euo pipefail

cd "$(dirname "$0")/.."
RUN_TESTS=0
RUN_DEMO=0
for arg in "$@"; do
    case "$arg" in
        --test) RUN_TESTS=1 ;;
        --demo) RUN_DEMO=1 ;;
        *) echo "usage: bash scripts/setup.sh [--demo] [--test]" >&2; exit 2 ;;
    esac
done

say() { echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }

# --- 1. virtual environment ---------------------------------------------------
if [ ! -x .venv/bin/python ]; then
    say "creating .venv with $("${PYTHON:-python3}" --version)"
    "${PYTHON:-python3}" -m venv .venv
fi
PY=.venv/bin/python
say "upgrading pip"
"$PY" -m pip install --quiet --upgrade pip

# --- 2. torch -------------------------------------------------------------------
# A plain `pip install torch` (or letting mani-skill pull it in) downloads a multi-GB
# CUDA build. torch 2.13.0 is a CPU wheel on this machine kind's disk. A torch that is
# already installed and inside pyproject's range is kept as it is.
TORCH_STATE=$("$PY" - <<'EOF'
import importlib.metadata
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    from pip._vendor import tomli as tomllib
from pip._vendor.packaging.requirements import Requirement

with open("pyproject.toml", "rb") as f:
    deps = [Requirement(d) for d in tomllib.load(f)["project"]["dependencies"]]
wanted = next(r.specifier for r in deps if r.name == "torch")
try:
    have = importlib.metadata.version("torch")
except importlib.metadata.PackageNotFoundError:
    print("missing")
else:
    print(f"ok {have}" if wanted.contains(have, prereleases=True) else f"outside {have} (wanted {wanted})")
EOF
)
case "$TORCH_STATE" in
    ok*) say "torch ${TORCH_STATE#ok } already installed: keeping it" ;;
    *)   say "torch: $TORCH_STATE -> installing torch==2.13.0"
         "$PY" -m pip install --quiet torch==2.13.0 ;;
esac

# --- 3. the package ----------------------------------------------------------------
say "installing asymdex_ms (editable) with its test extras"
"$PY" -m pip install --quiet -e ".[test]"

# --- 4. Vulkan ---------------------------------------------------------------------
# Run the check as a file, not with -m, so that it does not depend on the package's
# __init__ importing cleanly.
install_vulkan_driver() {
    [ -r /etc/os-release ] && . /etc/os-release
    local os="${ID:-unknown} ${VERSION_ID:-}"
    [ "$(id -u)" = 0 ] || die "no usable Vulkan device, and not root: cannot install one. Install Mesa >= 24.3 lavapipe (mesa-vulkan-drivers) or a GPU Vulkan driver, then run this again."
    export DEBIAN_FRONTEND=noninteractive
    if [ "${ID:-}" = debian ] && [ "${VERSION_CODENAME:-}" = bookworm ]; then
        # Debian 12's own Mesa (22.3) is too old; bookworm-backports has Mesa 25.
        if ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources; then
            say "adding the bookworm-backports apt suite"
            cat > /etc/apt/sources.list.d/bookworm-backports.sources <<'EOF'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
        fi
        say "installing Mesa's Vulkan drivers from bookworm-backports (apt-get)"
        apt-get update -qq
        apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
    elif [ "${ID:-}" = debian ] && [ "${VERSION_ID%%.*}" -ge 13 ] 2>/dev/null; then
        # Debian 13 (trixie) and later ship Mesa >= 25.
        say "installing Mesa's Vulkan drivers (apt-get)"
        apt-get update -qq
        apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
    else
        die "no usable Vulkan device, and this script installs one only on Debian (this is: $os). Install Mesa >= 24.3 lavapipe (mesa-vulkan-drivers) or a GPU Vulkan driver, then run this again."
    fi
}

say "checking for a Vulkan device SAPIEN can use"
if ! "$PY" asymdex_ms/vulkan_check.py; then
    install_vulkan_driver
    say "checking again"
    "$PY" asymdex_ms/vulkan_check.py || die "still no usable Vulkan device after installing Mesa (see above). Install Mesa >= 24.3 lavapipe or a GPU Vulkan driver."
fi

# --- 5. a C++ compiler, for the compiled control path (ASYMDEX_COMPILE=1) ---------------
if ! command -v g++ >/dev/null && ! command -v c++ >/dev/null; then
    [ -r /etc/os-release ] && . /etc/os-release
    if [ "$(id -u)" = 0 ] && [ "${ID:-}" = debian ]; then
        say "installing g++ for the compiled control path (apt-get)"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq g++ >/dev/null
    else
        say "no C++ compiler: the compiled control path (ASYMDEX_COMPILE=1) would run eagerly; install g++ for it"
    fi
fi

# --- 6. assets -------------------------------------------------------------------------
say "building assets (python -m asymdex_ms.assets)"
"$PY" -m asymdex_ms.assets

# --- 7. tests ------------------------------------------------------------------------
if [ "$RUN_TESTS" = 1 ]; then
    # most tests keep one core busy: one pytest worker per core, at most 4 (each holds its own envs and Ray)
    workers=$(nproc); [ "$workers" -gt 4 ] && workers=4
    say "running the tests ($workers pytest workers)"
    rc=0
    "$PY" -m pytest -q -n "$workers" || rc=$?
    case "$rc" in
        0) say "tests passed" ;;
        5) die "pytest collected no tests: that counts as a failure" ;;
        *) die "tests failed (pytest exit code $rc)" ;;
    esac
fi
# --- 8. the main job, small default ----------------------------------------------------
if [ "$RUN_DEMO" = 1 ]; then
    say "rendering BlockInCup-v1 off-screen (python -m asymdex_ms.render)"
    "$PY" -m asymdex_ms.render --env-id BlockInCup-v1 --out videos/BlockInCup-v1.mp4
    say "a short PPO run on BlockInCup-v1, then its evaluation with a video (python -m asymdex_ms.ppo)"
    rm -rf runs/demo  # the demo's own run from an earlier --demo
    "$PY" -m asymdex_ms.ppo --env-id BlockInCup-v1 --space asymdex --exp-name demo --total-timesteps 2048 --num-steps 64
    "$PY" -m asymdex_ms.ppo --evaluate --checkpoint runs/demo/checkpoints/latest.pt --num-eval-episodes 2 --capture-video
fi
say "done"
