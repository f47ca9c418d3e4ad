#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Re-take docs/ui_panel.png: build the legacy zip, then run tools/ui_screenshot.py in a windowed Blender
# under Xvfb with a throwaway user dir. Usage: tools/ui_screenshot.sh [OUT.png] [extra script args...]
# Env: BLENDER (default /usr/bin/blender), SCREEN (Xvfb screen, default 1600x1600x24).
set -euo pipefail
cd "$(dirname "$0")/.."
blender=${BLENDER:-/usr/bin/blender}
out=${1:-docs/ui_panel.png}
shift || true
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir "$tmp/user"
zip=$(python3 -c 'import importlib.util, sys
spec = importlib.util.spec_from_file_location("b", "build.py"); b = importlib.util.module_from_spec(spec)
spec.loader.exec_module(b); print(b.build_legacy_zip(__import__("pathlib").Path(sys.argv[1])))' "$tmp/dist")
# Debian's Blender takes its Python prefix from the first python3.x on PATH: keep pyenv/venvs off it.
env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin BLENDER_USER_RESOURCES="$tmp/user" \
    xvfb-run -a -f "$tmp/Xauthority" -s "-screen 0 ${SCREEN:-1600x1600x24}" \
    "$blender" --factory-startup --enable-event-simulate --python-exit-code 1 \
    --python tools/ui_screenshot.py -- --zip "$zip" --out "$tmp/shot/ui_panel.png" \
    --bvh sample_bvh/trial001_like_reach.bvh --bake "$@"
mkdir -p "$(dirname "$out")"
cp "$tmp/shot/ui_panel.png" "$out"
python3 -c 'import json, sys; r = json.load(open(sys.argv[1])); print({k: r[k] for k in ("draw_calls", "png", "seconds")})' \
    "$tmp/shot/ui_panel.json"
echo "wrote $out"
