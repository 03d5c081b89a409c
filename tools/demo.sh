#!/usr/bin/env bash
# make demo: Genov's standard points for the paper's example, through qgis_process.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out="$root/build/demo"
mkdir -p "$out"
"$root/tools/qgis_process.sh" run stereorefraction:standardpoints -- \
    SCALE=1200000 FOCAL_LENGTH=200 HALF_WIDTH=70 BASE=70 ANGLES=given \
    OUTPUT="$out/standard_points.csv" REPORT="$out/standard_points.html" 2>/dev/null \
    | grep -v -e '^$' -e '^TABLE:' | sed -n '/point 1/,$p'
echo
echo "Standard points table: $out/standard_points.csv"
echo "Report:                $out/standard_points.html"
