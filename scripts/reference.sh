#!/usr/bin/env bash
# Regenerate the committed reference: train every reference run with the default profile from a
# fresh `crane gen-worlds` (default seed: byte-identical to the committed data/worlds), evaluate each
# on the full 600-trial protocol, compare, and copy the small artifacts (no checkpoints, no replay)
# into runs/reference/ and reports/reference/.
# About 30 min of CPU per run alone on a 2-core machine; two run side by side with --threads 1.
# Each `crane train` resumes from its last checkpoint if the script is killed and started again.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
WORK=${WORK:-runs/work}
WORLDS=${WORLDS:-$WORK/worlds}
[ -f "$WORLDS/train/manifest.json" ] || crane gen-worlds --out "$WORLDS"
for f in {train,test,val}/{worlds,tasks}.parquet; do
  cmp -s "$WORLDS/$f" "data/worlds/$f" || { echo "fresh $f differs from data/worlds/$f" >&2; exit 1; }
done

train() {  # name, extra args...
  local name=$1; shift
  local run="$WORK/$name" args=(--worlds "$WORLDS/train" --eval-worlds "$WORLDS/val" --threads 1 "$@")
  if [ -f "$run/checkpoints/last/state.json" ]; then
    crane train --run "$run" --resume "${args[@]}"
  else
    crane train --run "$run" --force "${args[@]}"
  fi
}
# Two at a time on two cores.
train hybrid-td3 --algo hybrid-td3 --her near & train td3 --algo td3 --her near & wait
train dueling-dqn --algo dueling-dqn --her near & train hybrid-td3-priority --algo hybrid-td3 --her priority & wait
train hybrid-td3-her-none --algo hybrid-td3 --her none

[ -f "$WORK/grid/eval/summary.json" ] || crane eval --planner grid --run-name "$WORK/grid" --trials 600
for name in hybrid-td3 hybrid-td3-priority hybrid-td3-her-none td3 dueling-dqn; do
  crane eval --policy "$WORK/$name" --trials 600
done
for name in hybrid-td3 hybrid-td3-priority td3 dueling-dqn; do  # beyond the paper: the lidar shield
  crane eval --policy "$WORK/$name" --trials 600 --shield 0.5
done
mkdir -p runs/reference
for name in hybrid-td3 hybrid-td3-priority hybrid-td3-her-none td3 dueling-dqn grid; do
  dst="runs/reference/$name"; rm -rf "$dst"; mkdir -p "$dst"
  for f in config.json policy.safetensors policy.json metrics.parquet evals.parquet; do
    [ -f "$WORK/$name/$f" ] && cp "$WORK/$name/$f" "$dst/"
  done
  for ev in eval eval-shield; do
    if [ -d "$WORK/$name/$ev" ]; then
      mkdir -p "$dst/$ev"
      cp "$WORK/$name/$ev"/{summary.json,trials.parquet,paths.parquet} "$dst/$ev/"
    fi
  done
done
crane compare runs/reference/hybrid-td3 runs/reference/hybrid-td3-priority runs/reference/td3 \
  runs/reference/dueling-dqn runs/reference/grid --out reports/reference
crane compare runs/reference/hybrid-td3/eval-shield runs/reference/hybrid-td3-priority/eval-shield \
  runs/reference/td3/eval-shield runs/reference/dueling-dqn/eval-shield runs/reference/grid --out reports/reference-shield
crane compare runs/reference/hybrid-td3-priority runs/reference/hybrid-td3 runs/reference/hybrid-td3-her-none \
  --out reports/reference-her-ablation
# The committed no-HER run keeps no policy (only its eval): lean repository.
rm -f runs/reference/hybrid-td3-her-none/policy.safetensors runs/reference/hybrid-td3-her-none/policy.json
