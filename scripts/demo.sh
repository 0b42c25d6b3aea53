#!/usr/bin/env bash
# Sets everything up (see scripts/setup.sh) and runs the main job, the end-to-end demo
# (deploy/demo.py: router, simulated robot, perception worker, NLU service, the paper's six
# instructions, figures in out/demo/). Extra arguments go to the demo, e.g. `--site site2`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export OMP_WAIT_POLICY=PASSIVE
exec .venv/bin/python -m deploy.demo "$@"
