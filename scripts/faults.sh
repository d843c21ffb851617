#!/usr/bin/env bash
# Fault injection on the smoke profile (after `make smoke`): SIGKILL each long stage at a random
# point, rerun, compare with an uninterrupted run; change a param after a finished run and check
# the output changes. Details and guarantees: docs/reliability.md. Usage: scripts/faults.sh [--kills N] [--seed S]
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}" HF_HUB_OFFLINE=1 TOKENIZERS_PARALLELISM=false
exec .venv/bin/python scripts/faults.py --seed "${FAULTS_SEED:-$(date +%j)}" "$@"
