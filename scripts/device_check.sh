#!/usr/bin/env bash
# On the device machine (the `run` tool), from the repo root, with `.whl` carried
# (scripts/device_wheels.sh, run here first):
#   1. `wizard check-device`: the paper check's steps on the GPU, then one generation's time at
#      paper size, expert-training samples/s in bf16 at batch 32 and rollout steps/s with the
#      real-size policy (at most DEVICE_CHECK_SECONDS, default 420);
#   2. the rank-scaling benchmark on the GPU in bf16 (at most 120 s).
# Results go to $OUT (the tool's folder), else bench/results/: device_check.json,
# rank_scaling-cuda-bfloat16.json and the log. The exit status is check-device's.
# Arguments go to check-device; a dry run here, on the CPU at one layer:
#   DEVICE_CHECK_SECONDS=1800 PYTHON=.venv/bin/python OUT=/tmp/dc scripts/device_check.sh \
#     --layers 1 --vision-layers 1 --batch-size 4
set -uo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"  # the device image's python3 holds its torch
out="${OUT:-bench/results}"
mkdir -p "$out"
if compgen -G ".whl/*.whl" > /dev/null; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl/*.whl \
    || { echo "device_check: installing the carried wheels failed" >&2; exit 1; }
  export PYTHONPATH="/tmp/site:$PWD${PYTHONPATH:+:$PYTHONPATH}"
else
  echo "device_check: no .whl/ carried; using this machine's packages" >&2
  export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
fi
export HF_HUB_OFFLINE=1 TOKENIZERS_PARALLELISM=false PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | tee "$out/device_check.log"
timeout "${DEVICE_CHECK_SECONDS:-420}" "$PY" -m wizard_core.cli check-device --out "$out/device_check.json" "$@" \
  2>&1 | tee -a "$out/device_check.log"
rc=${PIPESTATUS[0]}
if "$PY" -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
  timeout 120 "$PY" bench/bench_rank_scaling.py --device cuda --dtype bfloat16 2>&1 | tee -a "$out/device_check.log"
  cp bench/results/rank_scaling-cuda-bfloat16.json "$out/" 2>/dev/null || true
else
  echo "device_check: no GPU, rank scaling skipped" | tee -a "$out/device_check.log"
fi
exit "$rc"
