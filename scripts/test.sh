#!/usr/bin/env bash
# Sets everything up, then runs the whole test suite, two test processes at a time (a few minutes
# on 2 CPU cores; the slow tests run real trainers and evaluators as subprocesses). Extra arguments
# go to pytest: `bash scripts/test.sh -m "not slow"` runs the fast tier only. The ten slowest tests
# are listed at the end, to keep the suite within its few minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -n 2 --durations=10 "$@"
