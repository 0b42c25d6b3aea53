#!/usr/bin/env bash
# Sets everything up (see scripts/setup.sh) and runs the main job, the end-to-end demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export OMP_WAIT_POLICY=PASSIVE
exec .venv/bin/python -m robot_agent.demo "$@"
