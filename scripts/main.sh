#!/usr/bin/env bash
# Set up (if needed) and run the main job on its defaults: evaluate the committed reference policies
# on the first 60 trials of the paper's protocol (repeat 0 of every test lift) and compare them with
# the reference planner: the paper's Table 1 in minutes, in reports/quick/; then the same learned
# policies behind the lidar shield (`crane eval --shield 0.5`), in reports/quick-shield/. The committed reference
# itself stays untouched (copies are evaluated under runs/quick/, which this script owns: --force). Without a committed reference it
# generates the worlds and trains the hybrid planner with the default profile instead.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS=0
bash scripts/setup.sh
. .venv/bin/activate
[ -f data/worlds/test/manifest.json ] || crane gen-worlds
TRIALS=${TRIALS:-60}
if [ -d runs/reference ]; then
  runs=() shielded=()
  # every committed reference policy (three seeds per method: crane compare pools them per method), then the grid planner
  for ref in runs/reference/*/policy.safetensors runs/reference/grid/eval; do
    [ -e "$ref" ] || continue
    name=$(basename "$(dirname "$ref")")
    dst="runs/quick/$name"
    mkdir -p "$dst"
    if [ "$name" = grid ]; then
      crane eval --planner grid --run-name "$dst" --trials "$TRIALS" --force
    else
      src="runs/reference/$name"
      cp "$src"/config.json "$src"/policy.* "$dst"/
      cp "$src"/metrics.parquet "$src"/evals.parquet "$dst"/ 2>/dev/null || true
      crane eval --policy "$dst" --trials "$TRIALS" --force
      crane eval --policy "$dst" --trials "$TRIALS" --shield 0.5 --force
      shielded+=("$dst/eval-shield")
    fi
    runs+=("$dst")
  done
  crane compare "${runs[@]}" --out reports/quick
  results="reports/quick/table.md"
  if [ ${#shielded[@]} -gt 0 ]; then
    crane compare "${shielded[@]}" runs/quick/grid --out reports/quick-shield
    results="$results and reports/quick-shield/table.md"
  fi
else
  crane train
  results="runs/hybrid-td3-priority-s0 (policy.safetensors, metrics.parquet, evals.parquet)"
fi
echo "main.sh done in $((SECONDS / 60)) min $((SECONDS % 60)) s: results in $results"
