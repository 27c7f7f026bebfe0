#!/usr/bin/env bash
# The prepared GPU check (bench/throughput/gpu_check.py): synthetic data through every command on CUDA, compared with the CPU.
#
#   bench/gpu_check.sh [OUT_DIR]                       one or more GPUs, a few minutes (1,200 scenarios, hidden 128)
#   bench/gpu_check.sh --cpu [OUT_DIR] [--scenarios N] the same steps on the CPU, small (the test suite runs this)
#
# Prints one line per check (ok / FAILED) and writes OUT_DIR/gpu_check.json (default build/gpu_check); record the
# figures in docs/bench/gpu.md. Python: $PYTHON, else .venv/bin/python, else python3; run from anywhere.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
py=${PYTHON:-$root/.venv/bin/python}
[ -x "$py" ] || py=python3
mode=cuda
if [ "${1:-}" = "--cpu" ]; then
  mode=cpu
  shift
fi
out=${1:-build/gpu_check}
[ $# -gt 0 ] && shift
out="$(mkdir -p "$out" && cd "$out" && pwd)"
cd "$root"
export OMP_WAIT_POLICY=PASSIVE
exec "$py" -m bench.throughput.gpu_check --mode "$mode" --out "$out" "$@"
