#!/usr/bin/env bash
# The whole pipeline on the generated samples in data_samples/ (no downloads), into OUT (default build/demo).
#   Argoverse 1: preprocess -> sample-goals -> train-stage1 -> pseudo-label -> train-setpred -> predict
#                (set predictor, optimiser, NMS) -> evaluate against the known truth -> ablation -> figures
#   Argoverse 2 and Waymo: preprocess -> sample-goals -> a figure of random samples
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-build/demo}
dtnt=${DTNT:-$here/../.venv/bin/dtnt}
[ -x "$dtnt" ] || dtnt=dtnt
rm -rf "$out"
mkdir -p "$out"
step() { printf '\n== %s\n' "$*"; }

av1="$out/argoverse1"
step "Argoverse 1: preprocess and dense goals"
"$dtnt" preprocess --format argoverse1 --input "$here/argoverse1/data" --map-dir "$here/argoverse1/map_files" \
  --data "$av1" --workers 2
"$dtnt" sample-goals --data "$av1" --workers 2

step "Argoverse 1: stage 1 (small: the demo has 16 scenarios)"
"$dtnt" train-stage1 --data "$av1" --out "$out/runs/stage1" --epochs 8 --lr-step 3 --batch-size 8 --hidden 64 \
  --device cpu --seed 0

step "Argoverse 1: heatmaps and offline pseudo-labels (100 ms per sample)"
"$dtnt" pseudo-label --data "$av1" --checkpoint "$out/runs/stage1/model.pt" --time-ms 100 --workers 2 --device cpu

step "Argoverse 1: stage 2, the goal set predictor"
"$dtnt" train-setpred --data "$av1" --checkpoint "$out/runs/stage1/model.pt" --out "$out/runs/setpred" \
  --epochs 3 --batch-size 8 --device cpu --seed 0

step "Argoverse 1: predict with each goal selector, evaluate against the truth"
for selector in setpred optimize nms; do
  "$dtnt" predict --data "$av1" --checkpoint "$out/runs/setpred/model.pt" --selector "$selector" \
    --out "$out/predictions-$selector.parquet" --device cpu
  "$dtnt" evaluate --data "$av1" --predictions "$out/predictions-$selector.parquet" \
    --truth "$here/argoverse1/truth.parquet" --out "$out/metrics-$selector.json" > /dev/null
  echo "$selector: $(python3 -c 'import json,sys; m=json.load(open(sys.argv[1])); print({k: round(v, 3) for k, v in m["k6"].items()})' "$out/metrics-$selector.json")"
done
"$dtnt" ablation --data "$av1" --checkpoint "$out/runs/setpred/model.pt" --truth "$here/argoverse1/truth.parquet" \
  --out "$out/ablation" --device cpu
sample=$(python3 -c 'import pyarrow.parquet as pq,sys; print(pq.read_table(sys.argv[1], columns=["sample_id"])[0][0])' \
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
