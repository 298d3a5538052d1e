#!/usr/bin/env bash
# Set up .venv with crane and its dev tools. torch is pinned first to 2.13.0: on the project's
# machines that is the CPU build lying on disk; a bare `torch` would pull a multi-GB CUDA build.
# Elsewhere pip takes 2.13.0 from PyPI (any torch >= 2.2 works: set CRANE_TORCH to change the pin).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip 2>/dev/null || true
python -c "import torch" 2>/dev/null || python -m pip install -q "torch==${CRANE_TORCH:-2.13.0}"
python -m pip install -q -e ".[dev]"
