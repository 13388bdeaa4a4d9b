#!/usr/bin/env bash
# Full-order step cost on the GPU device tool: the same table as benchmarks/full_order.py, from the
# beam (2k spheres) to 2M spheres. Installs nothing (the carried .venv must already hold a CUDA
# jaxlib); every case is sized to ~2 s of stepping, and the whole script stops itself after
# BUDGET_S seconds (default 420, well inside the tool's 10-minute limit).
#   run: bash benchmarks/gpu.sh            (results in $OUT/gpu_full_order.json)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-/tmp}
BUDGET_S=${BUDGET_S:-420}
SIZES=${SIZES:-beam,20000,200000,2000000}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
"$PY" -c "import jax; print('jax', jax.__version__, jax.devices())"
timeout "$BUDGET_S" "$PY" benchmarks/full_order.py --sizes "$SIZES" --engine fast,general,floor \
    --budget 2 --ns-guess 5 --json "$OUT/gpu_full_order.json" || echo "stopped (rc $?) after ${BUDGET_S}s budget"
