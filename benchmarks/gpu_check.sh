#!/usr/bin/env bash
# One check of gcpi on a machine with one NVIDIA GPU, in about 10 minutes: installs the project with its `cuda`
# extra (into .venv, made if missing), checks that JAX sees the GPU, and writes one JSON of figures (TQC
# steps/s at 1 and 16 envs, the SimCLR step's share of the matmul peak, a 2-trial pipeline sweep sharing the
# GPU); benchmarks/gpu_check.py says what each figure is.
#
#   bash benchmarks/gpu_check.sh [OUT.json]          # default gpu_check.json
#   bash benchmarks/gpu_check.sh --cpu [OUT.json]    # every check on the CPU at small sizes, no cuda install
#   GCPI_PYTHON=python3 bash benchmarks/gpu_check.sh # an interpreter that has jax[cuda] and gcpi's needs
#                                                    # already (a machine without network): no install
#
# Exit 3: JAX sees no GPU (nothing after that is measured).
set -euo pipefail
cd "$(dirname "$0")/.."
cpu=()
if [[ "${1:-}" == "--cpu" ]]; then cpu=(--cpu); shift; fi
out=${1:-gpu_check.json}
if [[ -n "${GCPI_PYTHON:-}" ]]; then
  PY=$GCPI_PYTHON
else
  PY=.venv/bin/python
  make .venv/.installed-dev
  if [[ ${#cpu[@]} -eq 0 ]]; then "$PY" -m pip install -q -e '.[cuda]'; fi
fi
if [[ ${#cpu[@]} -eq 0 ]]; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
fi
exec "$PY" benchmarks/gpu_check.py "${cpu[@]}" --out "$out"
