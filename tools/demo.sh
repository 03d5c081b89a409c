#!/usr/bin/env bash
# make demo: simulate a Metric Camera pair, correct it, write build/demo/ (see tools/demo.py).
set -euo pipefail
cd "$(dirname "$0")/.."
QT_QPA_PLATFORM=offscreen /usr/bin/python3 tools/demo.py
