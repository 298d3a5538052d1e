#!/usr/bin/env bash
# Regenerate the committed reference: three seeds (0, 1, 2) of every compared method with the
# `default` profile, trained from a fresh `crane gen-worlds` (byte-identical to data/worlds), each
# evaluated on the paper's 600 trials and on the generalisation suite, plain and behind the lidar
# shield; then the small artifacts (no checkpoints, no replay) go to runs/reference/NAME-sS and the
# reports to reports/reference*/, and the README's results section is rendered from them
# (scripts/readme_results.py).
#
# Resumable: every `crane train` resumes from its last checkpoint, and an evaluation whose summary
# exists is not run again; kill it and start it again at will. Across machines: each finished training
# (and, once evaluated, its evaluations) is staged in $STAGE (runs/reference-next/NAME-sS, the same small
# artifacts as the reference; commit it), and a run missing from WORK whose stage folder holds a policy is
# copied from there instead of trained again. The stage holds one generation: a change to the default
# profile or the trainer empties it (git rm -r runs/reference-next), since a staged run is not checked
# against the code that copies it. Two runs at a time (`--threads 1`),
# each about 35-50 min of one core of a 2-core machine for the learned methods.
#   WORK=runs/work/ref bash scripts/reference.sh      # where runs are trained (default below)
#   METHODS="hybrid-td3 td3" bash scripts/reference.sh  # a subset
#   STAGE_ONLY=1 METHODS=td3 SEEDS=0,1 bash scripts/reference.sh  # train, evaluate and stage only: no
#                                                     # runs/reference, reports or README written
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
WORK=${WORK:-runs/work/ref}
STAGE=${STAGE:-runs/reference-next}
WORLDS=${WORLDS:-$WORK/worlds}
SEEDS=${SEEDS:-0,1,2}
METHODS=${METHODS:-hybrid-td3 td3 dueling-dqn hybrid-td3-her-near hybrid-td3-her-none}
[ -f "$WORLDS/train/manifest.json" ] || crane gen-worlds --out "$WORLDS"
for f in {train,test,val}/{worlds,tasks}.parquet; do
  cmp -s "$WORLDS/$f" "data/worlds/$f" || { echo "fresh $f differs from data/worlds/$f" >&2; exit 1; }
done

args_of() {  # the training options of each method: the default HER (the paper's priority) unless named
  case $1 in
    hybrid-td3) echo "--algo hybrid-td3" ;;
    td3) echo "--algo td3" ;;
    dueling-dqn) echo "--algo dueling-dqn" ;;
    hybrid-td3-her-near) echo "--algo hybrid-td3 --her near" ;;
    hybrid-td3-her-none) echo "--algo hybrid-td3 --her none" ;;
    *) echo "unknown method $1" >&2; exit 1 ;;
  esac
}
# The small artifacts; the HER ablations keep no policy (only their evaluations): a lean repository.
copy_run() {  # source run folder, destination
  local src=$1 dst=$2
  rm -rf "$dst"; mkdir -p "$dst"
  for f in config.json policy.safetensors policy.json metrics.parquet evals.parquet; do
    [ -f "$src/$f" ] && cp "$src/$f" "$dst/"
  done
  # a policy.json that names members/ (policy_members > 1) is an ensemble: its members travel with it
  [ -f "$dst/policy.json" ] && [ -d "$src/members" ] && cp -r "$src/members" "$dst/"
  # attempts the restart rule abandoned (restart_below): their record and tables, not their policies
  for att in "$src"/attempts/seed-*; do
    [ -d "$att" ] || continue
    mkdir -p "$dst/attempts/${att##*/}"
    for f in attempt.json metrics.parquet evals.parquet; do [ -f "$att/$f" ] && cp "$att/$f" "$dst/attempts/${att##*/}/"; done
  done
  for ev in eval eval-shield; do
    [ -d "$src/$ev" ] && mkdir -p "$dst/$ev" && cp "$src/$ev"/{summary.json,trials.parquet,paths.parquet} "$dst/$ev/"
  done
  for ev in suite suite-shield; do  # paths of the first set only
    [ -d "$src/$ev" ] || continue
    for set in "$src/$ev"/*/test; do
      rel=${set#"$src/"}; mkdir -p "$dst/$rel"; cp "$set"/{summary.json,trials.parquet} "$dst/$rel/"
    done
    [ -f "$src/$ev/seed-1/test/paths.parquet" ] && cp "$src/$ev/seed-1/test/paths.parquet" "$dst/$ev/seed-1/test/"
  done
}
finished_copy() {  # a run folder copied from the stage: a policy and no checkpoints
  [ -f "$1/policy.safetensors" ] && [ ! -d "$1/checkpoints" ]
}
fetch() {  # folder name under WORK, file that marks a finished stage entry: copies the entry if WORK lacks it
  if [ ! -e "$WORK/$1" ] && [ -f "$STAGE/$1/$2" ]; then
    mkdir -p "$WORK"; cp -r "$STAGE/$1" "$WORK/$1"; echo "$WORK/$1: copied from $STAGE" >&2
  fi
}
to_train() {  # the seeds of method $1 that still need `crane train`, comma-separated; fetches staged runs
  local out=() s
  for s in $seeds; do
    fetch "$1-s$s" policy.safetensors
    finished_copy "$WORK/$1-s$s" || out+=("$s")
  done
  (IFS=,; echo "${out[*]}")
}
stage() {  # a finished folder of WORK into the stage (git stores a file equal to a committed one once)
  copy_run "$WORK/$1" "$STAGE/$1"
}
seeds=${SEEDS//,/ }
for name in $METHODS; do
  todo=$(to_train "$name")
  if [ -n "$todo" ]; then
    # shellcheck disable=SC2046
    crane train --seeds "$todo" --parallel 2 --resume --run "$WORK/$name" --worlds "$WORLDS/train" \
      --threads 1 $(args_of "$name")
  fi
  for s in $seeds; do stage "$name-s$s"; done
done

evaluate() {  # run folder, eval folder name, crane eval options...
  local run=$1 folder=$2; shift 2
  [ -f "$run/$folder/summary.json" ] || [ -f "$run/$folder/seed-1/test/summary.json" ] ||
    crane eval --policy "$run" --workers 2 "$@"
}
fetch grid eval/summary.json
[ -f "$WORK/grid/eval/summary.json" ] || crane eval --planner grid --run-name "$WORK/grid" --trials 600
[ -d "$WORK/grid/suite" ] || crane eval --planner grid --run-name "$WORK/grid" --suite data/suite
stage grid
for name in $METHODS; do
  for s in $seeds; do
    run="$WORK/$name-s$s"
    evaluate "$run" eval --trials 600
    evaluate "$run" suite --suite data/suite
    if [ "${name#hybrid-td3-her-}" = "$name" ]; then  # beyond the paper: the lidar shield, compared methods only
      evaluate "$run" eval-shield --trials 600 --shield 0.5
      evaluate "$run" suite-shield --suite data/suite --shield 0.5
    fi
    stage "$name-s$s"
  done
done

if [ -n "${STAGE_ONLY:-}" ]; then
  echo "staged in $STAGE (commit it); runs/reference, the reports and the README are written by a run without STAGE_ONLY"
  exit 0
fi
mkdir -p runs/reference
# The single-seed references of the trainer before 2026-12-18 (git history keeps them).
for old in hybrid-td3 hybrid-td3-priority td3 dueling-dqn hybrid-td3-her-none; do rm -rf "runs/reference/$old"; done
for name in $METHODS; do
  for s in $seeds; do copy_run "$WORK/$name-s$s" "runs/reference/$name-s$s"; done
done
copy_run "$WORK/grid" runs/reference/grid
for s in $seeds; do rm -f runs/reference/hybrid-td3-her-{near,none}-s"$s"/policy.{safetensors,json}; done

ref() {  # the run folders (or, with FOLDER set, their FOLDER evaluations) of each method given
  for name in "$@"; do for s in $seeds; do echo "runs/reference/$name-s$s${FOLDER:+/$FOLDER}"; done; done
}
learned="hybrid-td3 td3 dueling-dqn"
# shellcheck disable=SC2046,SC2086
crane compare $(ref $learned) runs/reference/grid --out reports/reference
# shellcheck disable=SC2046,SC2086
crane compare $(FOLDER=suite ref $learned) runs/reference/grid/suite --out reports/reference-suite
# shellcheck disable=SC2046,SC2086
crane compare $(FOLDER=eval-shield ref $learned) runs/reference/grid --out reports/reference-shield
# shellcheck disable=SC2046,SC2086
crane compare $(FOLDER=suite-shield ref $learned) runs/reference/grid/suite --out reports/reference-suite-shield
# The committed HER ablation's near and no-HER runs decide by Q1 (trained before the greedy choice read Q2,
# commit dbfd49d): the default's row reads its Q1 evaluations of the same networks (eval-q1, suite-q1) where
# they exist, so every row of the ablation decides by one rule. A fresh run of this script has none: all min(Q1, Q2).
her_default() {  # FOLDER: eval or suite
  for s in $seeds; do
    d=runs/reference/hybrid-td3-s$s
    if [ -d "$d/$1-q1" ]; then echo "$d/$1-q1"; elif [ "$1" = eval ]; then echo "$d"; else echo "$d/$1"; fi
  done
}
# shellcheck disable=SC2046
crane compare $(her_default eval) $(ref hybrid-td3-her-near hybrid-td3-her-none) --out reports/reference-her-ablation
# shellcheck disable=SC2046
crane compare $(her_default suite) $(FOLDER=suite ref hybrid-td3-her-near hybrid-td3-her-none) \
  --out reports/reference-her-ablation-suite
# The README's results section, from these reports.
python scripts/readme_results.py
