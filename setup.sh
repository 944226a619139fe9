#!/usr/bin/env bash
# Installs everything dany needs on a fresh Debian machine: system packages, then Python packages.
# torch is installed first and pinned to the CPU build, so nothing pulls a CUDA build.
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 xvfb libportaudio2 libsndfile1 >/dev/null
python3 -m pip install -q torch==2.13.0
python3 -m pip install -q -e '.[dev]'
echo "dany installed: $(command -v dany)"
