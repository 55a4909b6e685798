#!/usr/bin/env bash
# Remakes docs/blender-samples/: the scene description of three sample frames
# (a pull and a pull-up, grasped; a bump, not) and Cycles' renders of it,
# plain and domain-randomised. About a minute here, after the venv.
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=target/bpy
[ -x "$venv/bin/python" ] || { python3 -m venv "$venv" && "$venv/bin/pip" install -q -r training/blender/requirements.txt; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cargo run --locked --quiet -- sim images --sample --hands mesh --scene --out "$tmp/raycaster"
out=docs/blender-samples
rm -rf "$out" && mkdir -p "$out"
frames="frame_000060 frame_002265 frame_006127"
"$venv/bin/python" - "$tmp/raycaster/scene.jsonl" "$out/scene.jsonl" $frames <<'PY'
import json, sys
src, dst, keep = sys.argv[1], sys.argv[2], set(sys.argv[3:])
lines = open(src).read().splitlines()
open(dst, "w").write("\n".join([lines[0]] + [l for l in lines[1:] if json.loads(l)["name"] in keep]) + "\n")
PY
"$venv/bin/python" training/blender/render_scene.py "$out/scene.jsonl" --out "$out/cycles" --samples 32
"$venv/bin/python" training/blender/render_scene.py "$out/scene.jsonl" --out "$tmp/randomised" --samples 32 --randomise 7
mkdir -p "$out/cycles-randomised" && cp -r "$tmp/randomised/images" "$tmp/randomised/depth" "$tmp/randomised/index.csv" "$tmp/randomised/render.json" "$out/cycles-randomised/"
# Paths in the VOC files relative to their folder, as committed.
sed -i -E "s#<path>.*/images/#<path>images/#" "$out"/cycles/images/*.xml "$out"/cycles-randomised/images/*.xml
"$venv/bin/python" - "$tmp/raycaster" "$out" $frames <<'PY'
import sys
from PIL import Image
ray, out, frames = sys.argv[1], sys.argv[2], sys.argv[3:]
w, h = 320, 180
sheet = Image.new("RGB", (3 * w + 20, len(frames) * (h + 10) - 10), "white")
for i, f in enumerate(frames):
    for j, d in enumerate([f"{ray}/images", f"{out}/cycles/images", f"{out}/cycles-randomised/images"]):
        sheet.paste(Image.open(f"{d}/{f}.png"), (j * (w + 10), i * (h + 10)))
sheet.quantize(colors=255, method=Image.Quantize.MEDIANCUT).save(f"{out}/contact-sheet.png", optimize=True)
PY
echo "docs/blender-samples remade"
