#!/usr/bin/env bash
# Sets everything up (see scripts/setup.sh) and runs the test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k keyspace`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export OMP_WAIT_POLICY=PASSIVE
exec .venv/bin/python -m pytest "$@"
