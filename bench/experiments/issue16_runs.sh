#!/usr/bin/env bash
# The runs behind docs/history.md, issue 16 sections 2b, 3c and 3d (CPU, this repository's venv).
#   bash bench/experiments/issue16_runs.sh OUT [SHARED]      # SHARED: the directory holding real_samples/
# Part 2b: 2,000 / 500 scenarios on the toy maps and on the real Argoverse 1 city maps, each evaluated on the
# 43 real samples. Part 3c / 3d: 10,000 / 1,000 toy-map scenarios, the set predictor with both label sources.
# About 25 min (2b) and 75 min (3c / 3d) on a 2-core machine.
set -euo pipefail
out=${1:?usage: issue16_runs.sh OUT [SHARED]}
shared=${2:-$(cd "$(dirname "$0")/../../.." && pwd)/shared}
maps=$shared/real_samples/argoverse1/map_files
d="${PYTHON:-.venv/bin/python} -m dtnt_pipeline"
mkdir -p "$out"

pipeline() {  # name scenarios_train scenarios_val seed_train seed_val stage1_epochs pseudo_ms [synth flags...]
  local o=$out/$1 ntr=$2 nva=$3 str=$4 sva=$5 epochs=$6 ms=$7
  shift 7
  $d synth --format argoverse1 --scenarios "$ntr" --seed "$str" --out "$o/synth_train" --workers 2 --overwrite "$@"
  $d synth --format argoverse1 --scenarios "$nva" --seed "$sva" --out "$o/synth_val" --workers 2 --overwrite "$@"
  for s in train val; do
    local m=$o/synth_$s/map_files
    [ $# -gt 0 ] && m=$maps
    $d preprocess --format argoverse1 --input "$o/synth_$s/data" --map-dir "$m" --data "$o/$s" --workers 2 --overwrite
    $d sample-goals --data "$o/$s" --workers 2 --overwrite
  done
  $d train-stage1 --data "$o/train" --val-data "$o/val" --out "$o/stage1" --epochs "$epochs" --device cpu --seed 0 --overwrite
  for s in train val; do
    $d pseudo-label --data "$o/$s" --checkpoint "$o/stage1/model.pt" --time-ms "$ms" --workers 2 --device cpu --overwrite
  done
  for src in neighbourhood offline; do
    $d train-setpred --data "$o/train" --val-data "$o/val" --checkpoint "$o/stage1/model.pt" --out "$o/setpred_$src" \
      --label-source "$src" --device cpu --seed 0 --overwrite
    $d ablation --data "$o/val" --checkpoint "$o/setpred_$src/model.pt" --truth "$o/synth_val/truth.parquet" \
      --time-ms "$([ "$ntr" -ge 10000 ] && echo 100 || echo 50)" --out "$o/ablation_$src" --device cpu
  done
}

# 2b: toy maps and real maps at 2,000 / 500, stage 1 6 epochs, then the 43 real samples
pipeline toy2k 2000 500 1 2 6 50
pipeline real2k 2000 500 1 2 6 50 --map-dir "$maps"
mkdir -p "$out/real_in"
ln -sf "$shared"/real_samples/argoverse1/forecasting_sample/*.csv "$out/real_in/"
for f in "$shared"/real_samples/argoverse1/train_like/*.csv; do ln -sf "$f" "$out/real_in/tl_$(basename "$f")"; done
$d preprocess --format argoverse1 --input "$out/real_in" --map-dir "$maps" --data "$out/real43" --workers 2 --overwrite
$d sample-goals --data "$out/real43" --workers 2 --overwrite
for m in toy2k real2k; do
  $d ablation --data "$out/real43" --checkpoint "$out/$m/setpred_offline/model.pt" --time-ms 50 \
    --out "$out/real43_$m" --device cpu
done

# 3c / 3d: 10,000 / 1,000, stage 1 10 epochs (the ablations at --time-ms 100)
pipeline toy10k 10000 1000 11 12 10 50
