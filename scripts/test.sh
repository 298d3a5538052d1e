#!/usr/bin/env bash
# Set up (if needed) and run the whole test suite on the CPU, spread over up to 4 pytest-xdist
# workers (one per core; CRANE_TEST_WORKERS=0 runs it in this process). Each test runs torch on
# one thread (tests/conftest.py), so the workers share the cores without oversubscribing them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
cores=$(nproc 2>/dev/null || echo 2)
workers=${CRANE_TEST_WORKERS:-$(( cores < 4 ? cores : 4 ))}
python -m pytest -n "$workers" --dist load "$@"
