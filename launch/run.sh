#!/usr/bin/env bash
# Start one silo per node of the config's topology on this machine:
#   launch/run.sh CONFIG [--set key=value ...] [--resume RUN_DIR]
# Extra torchrun options go in TORCHRUN_ARGS, e.g. TORCHRUN_ARGS="--max-restarts 2".
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
py="${PYTHON:-$here/.venv/bin/python}"
[ -x "$py" ] || py=python3
[ $# -ge 1 ] || { echo "usage: launch/run.sh CONFIG [--set key=value ...]" >&2; exit 2; }
exec "$py" -m dfl.cli run "$@"
