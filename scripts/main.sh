#!/usr/bin/env bash
# Set up (if needed) and run the main job on its defaults: generate the worlds, then train.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
[ -f data/worlds/train/manifest.json ] || crane gen-worlds
crane bench
