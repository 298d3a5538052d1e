#!/usr/bin/env bash
# Regenerate the committed reference: train every reference run with the default profile on the
# committed default world set, evaluate each on the full 600-trial protocol, compare, and copy the
# small artifacts (no checkpoints, no replay) into runs/reference/ and reports/reference/.
# Several hours of CPU in all; each `crane train` can be resumed with --resume if killed.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
[ -f data/worlds/train/manifest.json ] || crane gen-worlds
train() {  # name, extra args...
  local name=$1; shift
  [ -f "runs/work/$name/policy.safetensors" ] || crane train --run "runs/work/$name" "$@" \
    || crane train --run "runs/work/$name" --resume "$@"
}
train hybrid-td3 --algo hybrid-td3 --her near
train hybrid-td3-priority --algo hybrid-td3 --her priority
train td3 --algo td3 --her near
train dueling-dqn --algo dueling-dqn --her near
train hybrid-td3-her-none --algo hybrid-td3 --her none --epochs 12
[ -f runs/work/grid/eval/summary.json ] || crane eval --planner grid --run-name runs/work/grid --trials 600
for name in hybrid-td3 hybrid-td3-priority td3 dueling-dqn; do
  crane eval --policy "runs/work/$name" --trials 600
done
mkdir -p runs/reference
for name in hybrid-td3 hybrid-td3-priority td3 dueling-dqn grid; do
  dst="runs/reference/$name"; rm -rf "$dst"; mkdir -p "$dst/eval"
  for f in config.json policy.safetensors policy.json metrics.parquet evals.parquet; do
    [ -f "runs/work/$name/$f" ] && cp "runs/work/$name/$f" "$dst/"
  done
  cp runs/work/$name/eval/summary.json runs/work/$name/eval/trials.parquet runs/work/$name/eval/paths.parquet "$dst/eval/"
done
crane compare runs/reference/hybrid-td3 runs/reference/hybrid-td3-priority runs/reference/td3 \
  runs/reference/dueling-dqn runs/reference/grid --out reports/reference
