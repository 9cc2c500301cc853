#!/usr/bin/env bash
# Sets up gac_dmc on Debian with Python 3.11: MuJoCo's offscreen GL libraries, a virtualenv in .venv,
# and the Python packages at the tested versions in constraints.txt. torch is installed first, pinned:
# a dependency resolver left to pick torch on its own pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
SUDO=""
[ "$(id -u)" = 0 ] || SUDO=sudo
if command -v apt-get >/dev/null; then
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends \
    libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri python3-venv >/dev/null
fi
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu takes the CPU build where PyPI's is CUDA's.
.venv/bin/python -m pip install -q -c constraints.txt ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} \
  torch==2.13.0
.venv/bin/python -m pip install -q -c constraints.txt -e '.[test]'
echo "gac_dmc is set up in .venv ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
