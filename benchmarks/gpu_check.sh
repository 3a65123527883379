#!/usr/bin/env bash
# The GPU check: a fresh environment with JAX's CUDA wheels, then
# benchmarks/gpu_check.py (the demo bank's batch and one paper-grid BRT on the GPU and the
# CPU: seconds per BRT, sign agreement, largest difference). Under 5 minutes on one GPU.
#
#   benchmarks/gpu_check.sh                 # wheels from the package index
#   WHEELHOUSE=/path benchmarks/gpu_check.sh  # offline: jax[cuda12] and the deps as wheels there
#
# Record what it prints in benchmarks/RESULTS.md ("GPU check") with the machine.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
ENV=benchmarks/_work/gpu_venv
rm -rf "$ENV"
"$PY" -m venv "$ENV"
PIP=("$ENV/bin/pip" install --quiet --disable-pip-version-check)
if [[ -n "${WHEELHOUSE:-}" ]]; then
  PIP+=(--no-index --find-links "$WHEELHOUSE")
fi
start=$(date +%s)
"${PIP[@]}" -e . "jax[cuda12]"
echo "gpu_check: environment ready in $(( $(date +%s) - start )) s"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
"$ENV/bin/python" benchmarks/gpu_check.py "$@"
echo "gpu_check: done in $(( $(date +%s) - start )) s"
