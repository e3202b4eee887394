#!/usr/bin/env bash
# Opens a recording in the Rerun viewer of our crate's version on a virtual screen and saves
# what the viewer shows, without a display: a check that the file opens on its blueprint.
#   scripts/viewer_screenshot.sh RECORDING.rrd OUT.png [WIDTHxHEIGHT]
# Needs: the viewer (`make rrd-venv` installs rerun-sdk==0.36.3 into .venv-rrd) and, from
# Debian, `xvfb` and `mesa-vulkan-drivers` (the viewer renders with Vulkan on llvmpipe).
set -euo pipefail
rrd=${1:?usage: scripts/viewer_screenshot.sh RECORDING.rrd OUT.png [WIDTHxHEIGHT]}
png=${2:?usage: scripts/viewer_screenshot.sh RECORDING.rrd OUT.png [WIDTHxHEIGHT]}
size=${3:-1400x900}
rerun=${LMBOPE_RERUN:-$(dirname "$0")/../.venv-rrd/bin/rerun}
[ -x "$rerun" ] || { echo "no viewer at $rerun: run 'make rrd-venv' or set LMBOPE_RERUN" >&2; exit 1; }
command -v xvfb-run > /dev/null || { echo "xvfb-run missing: apt-get install xvfb mesa-vulkan-drivers" >&2; exit 1; }
[ -f "$rrd" ] || { echo "$rrd: no such recording" >&2; exit 1; }
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
rm -f "$png"
# The viewer exits with a non-zero status after --screenshot-to; the PNG is what counts.
timeout 300 xvfb-run -a -s "-screen 0 ${size}x24" "$rerun" "$rrd" --window-size "$size" \
  --screenshot-to "$png" > "$png.log" 2>&1 || true
[ -s "$png" ] || { echo "the viewer wrote no screenshot; its log: $png.log" >&2; exit 1; }
rm -f "$png.log"
echo "$png"
