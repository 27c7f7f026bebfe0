#!/usr/bin/env bash
# Remakes data_samples/ (byte-identical for the same code and seed): bash data_samples/make_samples.sh
# Uses the project's .venv/bin/dtnt when it exists, else `dtnt` on PATH; DTNT=/path/to/dtnt overrides both.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
if [ -z "${DTNT:-}" ]; then
  if [ -x "$root/.venv/bin/dtnt" ]; then DTNT="$root/.venv/bin/dtnt"; else DTNT=dtnt; fi
fi
sample() {  # format, number of scenarios
  "$DTNT" synth --format "$1" --scenarios "$2" --seed 0 --futures 256 --out "$here/$1" --overwrite --stats >/dev/null
  echo "data_samples/$1: $2 scenarios"
}
sample argoverse1 16
sample argoverse2 12
sample waymo 12
