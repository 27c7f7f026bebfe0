#!/usr/bin/env bash
# This tree's code against commit REV in one run (bench/throughput/compare.py): stage-1 training step, inference,
# collate, goal candidates and preprocess, interleaved A B A B, per wall and per CPU second, with the ratios.
#
#   bench/throughput/compare.sh REV [--scenes 500] [--rounds 3] [--threads 2] [--own-data] [--json FILE] ...
#
# Python: $PYTHON, else .venv/bin/python, else python3; run from anywhere. Exits 1 when a bench measured nothing.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$(dirname "$here")")"
py=${PYTHON:-$root/.venv/bin/python}
[ -x "$py" ] || py=python3
cd "$root"
PYTHONPATH="$root/src:$root" exec "$py" -m bench.throughput.compare "$@"
