#!/usr/bin/env bash
# Run /usr/bin/qgis_process.bin with this checkout as the plugin stereo_refraction,
# in a throw-away profile (a temporary HOME), offscreen.  Usage: tools/qgis_process.sh ARGS...
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/plugins" "$work/home"
ln -s "$root" "$work/plugins/stereo_refraction"
export HOME="$work/home" QGIS_PLUGINPATH="$work/plugins" QT_QPA_PLATFORM=offscreen
/usr/bin/qgis_process.bin plugins enable stereo_refraction >/dev/null 2>&1
/usr/bin/qgis_process.bin "$@"
