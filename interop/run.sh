#!/usr/bin/env bash
# Interop with tools no one here wrote, run by .ci/run:
#   0. pyKinovaGen3 (an independent symbolic Gen3 model) recomputes the
#      gravity fixture the Rust arm model is tested against.
#   1. Python mcap + mcap-ros2-support write a dump; `handover replay` reads it
#      and must release in its pull trial and hold in its push trial.
#   2. `handover record` writes a dump, `handover replay` a decision log;
#      rosbags and mcap read both back and check the values; Foxglove's own
#      TypeScript libraries (interop/foxglove, pinned in its package-lock)
#      decode and re-encode every message of those and of a simulated
#      session with camera frames and its log, and hold the annotations and
#      docs/foxglove-layout.json to Foxglove's definitions.
#   3. `handover sim windows` writes training windows numpy loads.
#   4. ONNX Runtime gives the golden probabilities of each shipped model.
#   5. tract (the controller's engine) and ONNX Runtime time the same models
#      on the same inputs in the same run: the ratio per model (the
#      engines bench in the tests' optimised dev profile).
#   6. `handover label` pre-labels rendered frames and a real photograph;
#      training/voc.py (the SSD training's reader) loads every XML.
#   7. Eclipse Cyclone DDS publishes a simulated session as ROS 2 topics in a
#      private network namespace (loopback only); `handover run` with the
#      ros2 source decides on it (joint states at 40 Hz, then 1 kHz),
#      survives its publisher being killed, records it, and with the torque
#      sign reversed on the wire names the torque-calibration fault and
#      releases nothing (ros2_live.py; the tested binary: CI builds one
#      optimised profile, see Cargo.toml).
# Needs: python3 (with venv), Node.js with npm, and the handover binary
# ($HANDOVER or target/debug).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
bin="${HANDOVER:-$root/target/debug/handover}"
venv="${INTEROP_VENV:-$root/target/interop-venv}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

if [ ! -x "$venv/bin/python" ] || ! cmp -s "$here/requirements.txt" "$venv/requirements.txt"; then
  rm -rf "$venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$here/requirements.txt"
  cp "$here/requirements.txt" "$venv/requirements.txt"
fi
py="$venv/bin/python"
export RUST_LOG=warn
# Scenarios 1 and 2 use the scripted source (idealised torques) and the
# fixture model it pairs with; the default is the simulator and the CNN.
scripted="$work/scripted.toml"
sed -e 's/^kind = "sim"$/kind = "scripted"/' \
    -e "s|^model = \"models/torque_cnn.onnx\"$|model = \"$root/models/torque_fixture.onnx\"|" \
    -e 's/^verdicts = "detector"$/verdicts = "ground-truth"/' \
    "$root/config.toml" > "$scripted"
grep -q '^kind = "scripted"$' "$scripted" && grep -q "torque_fixture.onnx\"$" "$scripted" \
  || { echo "interop: could not derive the scripted config from config.toml"; exit 1; }

echo "-- the arm model's gravity fixture is what pyKinovaGen3 (an independent Gen3 model) computes"
"$py" "$here/pykinova_gravity.py" --check "$root/tests/fixtures/pykinova_gravity.json"

echo "-- a dump written by Python's mcap-ros2-support replays"
"$py" "$here/write_dump.py" "$work/python.mcap"
"$bin" replay "$work/python.mcap" --config "$scripted" --log "$work/python.log.mcap" > "$work/python.out"
grep -q "trial 0 pull: released" "$work/python.out" || { cat "$work/python.out"; echo "pull trial not released"; exit 1; }
grep -q "trial 1 push: held" "$work/python.out" || { cat "$work/python.out"; echo "push trial not held"; exit 1; }
grep -q "60 images" "$work/python.out" || { cat "$work/python.out"; echo "images not read"; exit 1; }
"$py" "$here/check.py" --foreign-dump "$work/python.mcap" "$work/python.log.mcap"

echo "-- our dump and decision log read back with rosbags and mcap"
"$bin" record --config "$scripted" --out "$work/ours.mcap" --duration 4 > /dev/null
"$bin" replay "$work/ours.mcap" --config "$scripted" --log "$work/ours.log.mcap" > "$work/ours.out"
"$py" "$here/check.py" "$work/ours.mcap" "$work/ours.log.mcap"
echo "-- Foxglove's own libraries (npm: @mcap/core, @foxglove/rosmsg2-serialization) read our dumps and logs"
# A simulated session with camera frames and its decision log (the
# ImageAnnotations come from the detector on those frames), beside the
# recorded dump and log above; the layout in docs/ must name their topics.
"$bin" sim session --config "$root/config.toml" --frames --trials 2 --out "$work/frames.mcap" > /dev/null
"$bin" replay "$work/frames.mcap" --config "$root/config.toml" --log "$work/frames.log.mcap" > /dev/null
(cd "$here/foxglove" && npm ci --no-audit --no-fund --loglevel=error > /dev/null)
node "$here/foxglove/check.mjs" --layout "$root/docs/foxglove-layout.json" \
  "$work/ours.mcap" "$work/ours.log.mcap" "$work/frames.mcap" "$work/frames.log.mcap"
echo "-- simulated training windows load in numpy"
"$bin" sim windows --config "$root/config.toml" --repeats 2 --out "$work/windows" > /dev/null
"$py" - "$work/windows" <<'PY'
import csv, sys, collections
import numpy as np
d = sys.argv[1]
w = np.load(f"{d}/windows.npy")
rows = list(csv.DictReader(open(f"{d}/labels.csv")))
assert w.shape[1:] == (7, 40) and w.shape[0] == len(rows) and w.dtype == np.float32, (w.shape, w.dtype)
assert np.isfinite(w).all()
paper = collections.Counter(r["action"] for r in rows if r["kind"] == "paper")
assert sum(paper.values()) == 120 and set(paper.values()) == {20}, paper
labels = collections.Counter(r["label"] for r in rows)
assert len(labels) == 6 and all(int(r["label_index"]) in range(6) for r in rows), labels
print(f"{d}: windows {w.shape} {w.dtype}, paper windows {dict(paper)}, all labels {dict(labels)}")
PY
echo "-- ONNX Runtime agrees with the golden fixtures of the shipped models"
"$py" "$here/check_models.py" "$root"
echo "-- tract vs ONNX Runtime, one thread, same models and inputs, same run"
# The ratio's budget is the target (1.2) x the benchmarks' factor 3, for the
# vendored tract-core's AVX-512 kernels (vendor/tract-core/PATCH.md): without
# them the SSD is at 4.4-4.7 and fails it. A CPU without AVX-512F runs
# upstream's paths, so there the ratios are printed against no budget.
if grep -qw avx512f /proc/cpuinfo; then
  "$py" "$here/engine_ratio.py" --runs 200 --rounds 2 --max-ratio 3.6
else
  echo "engine_ratio: no budget: this CPU has no AVX-512F, so tract runs upstream's kernels (figures only)"
  "$py" "$here/engine_ratio.py" --runs 200 --rounds 2
fi
echo "-- handover label writes VOC pre-labels that the training pipeline's reader loads"
if [ -f "$root/models/hand_landmark_lite.onnx" ]; then
  "$bin" sim images --every 90 --out "$work/render" > /dev/null
  mkdir -p "$work/label/sim" "$work/label/photo"
  cp "$work/render/images/"*.png "$work/label/sim/"
  "$bin" label "$work/label/sim"
  "$bin" label "$work/label/sim" | grep -q " 0 XML written" || { echo "label overwrote existing XML"; exit 1; }
  photo="$root/target/landmarks-cache/handSrc.jpg"
  [ -f "$photo" ] && cp "$photo" "$work/label/photo/" && "$bin" label "$work/label/photo" --whole --rotation 90
  "$py" - "$work/label" "$root/training" <<'PY'
import glob, os, sys
sys.path.insert(0, sys.argv[2])
from voc import CLASSES, find_image, read_voc
folder = sys.argv[1]
for sub in ("sim", "photo"):
    xmls = sorted(glob.glob(os.path.join(folder, sub, "*.xml")))
    labels = []
    for x in xmls:
        fname, w, h, boxes, lab, diff = read_voc(x)
        assert find_image(x, fname), x
        assert w > 0 and h > 0 and boxes.shape == (len(lab), 4), (x, w, h, boxes.shape)
        labels += [CLASSES[i] for i in lab]
    counts = {c: labels.count(c) for c in CLASSES[1:]}
    print(f"{sub}: {len(xmls)} XML loaded by training/voc.py: {counts}")
    if sub == "sim":
        # The crop around the configured object box: every image has its object.
        assert xmls and counts["object"] == len(xmls), counts
    elif xmls:
        # The real photograph: one thumb and four fingers.
        assert (counts["thumb_tip"], counts["finger_tip"]) == (1, 4), counts
PY
else
  echo "skipped: models/hand_landmark_lite.onnx absent (training/landmarks/setup.sh; .ci/landmarks.sh runs it)"
fi
echo "-- Cyclone DDS publishes ROS 2 topics; the ros2 source decides on them"
if unshare -n true 2> /dev/null; then
  "$bin" sim session --config "$root/config.toml" --frames --trials 3 --out "$work/live.mcap" > /dev/null
  sed -e 's/^kind = "sim"$/kind = "ros2"/' -e 's/^domain_id = 0$/domain_id = 7/' \
      -e "s|\"models/|\"$root/models/|" "$root/config.toml" > "$work/ros2.toml"
  grep -q '^kind = "ros2"$' "$work/ros2.toml" || { echo "interop: could not derive the ros2 config"; exit 1; }
  stale_ms="$(sed -n 's/^torque_stale_ms = \([0-9]*\)$/\1/p' "$work/ros2.toml")"
  unshare -n "$py" "$here/ros2_live.py" --handover "$bin" --config "$work/ros2.toml" \
    --dump "$work/live.mcap" --out "$work/live" --stale-ms "$stale_ms"
else
  echo "skipped: no private network namespace here (unshare -n needs root or user namespaces)"
fi
echo "interop: all scenarios ok"
