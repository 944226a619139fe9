#!/usr/bin/env bash
# Sets up dany on a fresh Debian/Ubuntu machine: system packages from apt, then a virtual
# environment (.venv, or $DANY_VENV) with the CPU build of torch and dany itself.
# Run it again at any time: every step is idempotent.
set -euo pipefail
cd "$(dirname "$0")"
VENV="${DANY_VENV:-.venv}"
TORCH="torch==2.13.0"  # the pin in pyproject.toml
CPU_INDEX="https://download.pytorch.org/whl/cpu"
say() { printf '\n==> %s\n' "$*"; }

SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
say "system packages: EGL and Mesa (headless rendering), Xvfb, PortAudio, libsndfile, python3-venv"
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 xvfb \
    libportaudio2 libsndfile1 python3-venv >/dev/null

if [ ! -x "$VENV/bin/python" ]; then
    say "virtual environment: $VENV"
    python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"

if "$PY" -c "import torch" 2>/dev/null; then
    say "torch: $("$PY" -c 'import torch; print(torch.__version__)') already installed"
elif curl -fsS --max-time 5 -o /dev/null "$CPU_INDEX/torch/" 2>/dev/null; then
    say "torch: the CPU build from PyTorch's CPU wheel index ($CPU_INDEX)"
    "$PY" -m pip install -q --index-url "$CPU_INDEX" "$TORCH"
else
    say "torch: $CPU_INDEX is out of reach; installing the plain pin ($TORCH)"
    "$PY" -m pip install -q "$TORCH"
fi

say "dany and its Python dependencies (editable install, with the test tools and the webcam's MediaPipe)"
"$PY" -m pip install -q -e '.[dev,webcam]'

say "done: $("$VENV/bin/dany" --version)"
cat <<MSG
Run dany with
    source $VENV/bin/activate && dany --help
or without activating:
    $VENV/bin/dany --help
Tests:
    CI=1 $VENV/bin/python -m pytest
MSG
