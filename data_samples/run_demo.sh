#!/usr/bin/env bash
# The whole pipeline on the generated samples in data_samples/ (no downloads), into OUT (default build/demo).
#   Argoverse 1: the models are trained on 1,500 more synthetic scenarios made here by `dtnt synth` (16 are too
#   few to learn from): preprocess -> sample-goals -> train-stage1 -> pseudo-label -> train-setpred; then
#   data_samples/argoverse1 is the held-out set: predict (set predictor, optimiser, NMS) -> evaluate against
#   its known truth -> ablation -> figures.
#   Argoverse 2 and Waymo: preprocess -> sample-goals -> a figure of random samples.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-build/demo}
dtnt=${DTNT:-$here/../.venv/bin/dtnt}
[ -x "$dtnt" ] || dtnt=dtnt
py=${PYTHON:-$here/../.venv/bin/python}
[ -x "$py" ] || py=python3
rm -rf "$out"
mkdir -p "$out"
step() { printf '\n== %s\n' "$*"; }

av1="$out/argoverse1"
train="$out/train"
step "Argoverse 1 training set: 1,500 synthetic scenarios, preprocess and dense goals"
"$dtnt" synth --format argoverse1 --scenarios 1500 --seed 7 --out "$out/synth_train" --workers 2
"$dtnt" preprocess --format argoverse1 --input "$out/synth_train/data" --map-dir "$out/synth_train/map_files" \
  --data "$train" --workers 2
"$dtnt" sample-goals --data "$train" --workers 2
step "Argoverse 1 held-out set (data_samples/argoverse1): preprocess and dense goals"
"$dtnt" preprocess --format argoverse1 --input "$here/argoverse1/data" --map-dir "$here/argoverse1/map_files" \
  --data "$av1" --workers 2
"$dtnt" sample-goals --data "$av1" --workers 2

step "Argoverse 1: stage 1"
OMP_WAIT_POLICY=PASSIVE "$dtnt" train-stage1 --data "$train" --val-data "$av1" --out "$out/runs/stage1" \
  --epochs 4 --lr-step 2 --batch-size 32 --hidden 64 --device cpu --seed 0

step "Argoverse 1: heatmaps and offline pseudo-labels"
"$dtnt" pseudo-label --data "$train" --checkpoint "$out/runs/stage1/model.pt" --time-ms 20 --workers 2 --device cpu
"$dtnt" pseudo-label --data "$av1" --checkpoint "$out/runs/stage1/model.pt" --time-ms 100 --workers 2 --device cpu

step "Argoverse 1: stage 2, the goal set predictor"
"$dtnt" train-setpred --data "$train" --val-data "$av1" --checkpoint "$out/runs/stage1/model.pt" \
  --out "$out/runs/setpred" --epochs 3 --batch-size 32 --device cpu --seed 0

step "Argoverse 1: predict with each goal selector, evaluate against the truth"
for selector in setpred optimize nms; do
  "$dtnt" predict --data "$av1" --checkpoint "$out/runs/setpred/model.pt" --selector "$selector" \
    --out "$out/predictions-$selector.parquet" --device cpu
  "$dtnt" evaluate --data "$av1" --predictions "$out/predictions-$selector.parquet" \
    --truth "$here/argoverse1/truth.parquet" --out "$out/metrics-$selector.json" > /dev/null
  echo "$selector: $("$py" -c 'import json,sys; m=json.load(open(sys.argv[1])); print({k: round(v, 3) for k, v in m["k6"].items() if isinstance(v, (int, float))})' "$out/metrics-$selector.json")"
done
"$dtnt" ablation --data "$av1" --checkpoint "$out/runs/setpred/model.pt" --truth "$here/argoverse1/truth.parquet" \
  --out "$out/ablation" --device cpu
sample=$("$py" -c 'import pyarrow.parquet as pq,sys; print(pq.read_table(sys.argv[1], columns=["sample_id"])[0][0])' \
  "$out/predictions-setpred.parquet")
"$dtnt" plot --data "$av1" --sample-id "$sample" --predictions "$out/predictions-nms.parquet" \
  --predictions "$out/predictions-optimize.parquet" --predictions "$out/predictions-setpred.parquet" \
  --compare nms,optimize,setpred --out "$out/figures/compare.png"
"$dtnt" plot --data "$av1" --random 9 --seed 0 --predictions "$out/predictions-setpred.parquet" \
  --out "$out/figures/argoverse1-grid.png"

step "Argoverse 2 and Waymo: preprocess, dense goals (lane polygons for Argoverse 2), figures"
"$dtnt" preprocess --format argoverse2 --input "$here/argoverse2" --data "$out/argoverse2"
"$dtnt" sample-goals --data "$out/argoverse2" --region both
"$dtnt" plot --data "$out/argoverse2" --random 4 --seed 0 --out "$out/figures/argoverse2-grid.png"
"$dtnt" preprocess --format waymo --input "$here/waymo" --data "$out/waymo"
"$dtnt" sample-goals --data "$out/waymo"
"$dtnt" plot --data "$out/waymo" --random 4 --seed 0 --out "$out/figures/waymo-grid.png"

step "done: outputs in $out (metrics-*.json, ablation/, figures/)"
