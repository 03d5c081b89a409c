#!/usr/bin/env bash
# make bench: see tools/bench.py (a benchmark, not a test).
set -euo pipefail
cd "$(dirname "$0")/.."
QT_QPA_PLATFORM=offscreen /usr/bin/python3 tools/bench.py
