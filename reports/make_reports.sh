#!/usr/bin/env bash
# Regenerate the committed evaluation reports (reports/paper, reports/paper_study, reports/opencap, reports/cmu).
# Usage (from the repository root):  bash reports/make_reports.sh [--quick]
# opencap needs ../shared/data/opencap-expert1 (or TORCHMOTION_DATA); cmu uses ../shared/data/cmu-mocap6 where
# present, else the subset shipped inside torchmotion.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
for name in paper paper_study opencap cmu; do
  echo "== $name" >&2
  "$PY" -m torchmotion.cli evaluate --config "configs/$name.yaml" --out "reports/$name" "$@"
done
