#!/usr/bin/env python3
"""How well a fingertip box's depth readings give the fingertip's depth.

The controller reads a fingertip's depth from the depth pixels under its box
(src/vision/depth.rs). A box at the object's edge is often more background
than finger, so the median of its readings can be the wall behind. This
study compares estimators on rendered image sets (`handover sim images`:
images/, depth/ at half size, index.csv with the true fingertip points in the
camera frame): for each true fingertip matched to a box of its class (box
centre within 6 px of the tip's projection), the estimate minus the true
depth of the tip joint.

Boxes: the shipped SSD's detections (score >= 0.5, the controller's
threshold), or with --truth the labelled boxes (difficult ones included).

    target/train-venv/bin/python training/tip_depth_study.py \\
        target/data/images-collection-mesh target/data/images-collection --every 4

Estimators: "median" of all readings (the object's depth, and the tips' before
the change), "nearest cluster" (the controller's tip depth: readings sorted,
split where neighbours differ by more than 5 cm, the median of the nearest
cluster with at least a fifth of the readings and at least two), and the 25th
percentile for comparison.

A second depth sensor: render the sets again with `--depth-sensor
flying-pixels` (sim images) and pass those folders.
"""

import argparse
import csv
import json
import math
import os
import re
import sys
import xml.etree.ElementTree as ET

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TIPS = ("thumb", "index", "middle", "ring", "little")
GAP_M, SHARE = 0.05, 0.2  # src/vision/depth.rs: TIP_CLUSTER_GAP_M, TIP_CLUSTER_SHARE
MATCH_PX = 6.0


def intrinsics(config_path, width, height):
    text = open(config_path).read()

    def num(key):
        return float(re.search(rf"^{key} = ([0-9.]+)", text, re.M).group(1))

    sx, sy = width / num("calibration_width"), height / num("calibration_height")
    # Pixel centres at integers, as camera::Intrinsics::scaled keeps them.
    return num("fx") * sx, num("fy") * sy, (num("cx") + 0.5) * sx - 0.5, (num("cy") + 0.5) * sy - 0.5


def readings(depth_m, box, width, height):
    """The valid depth pixels under a colour box (the controller's depth_window)."""
    h, w = depth_m.shape
    sx, sy = w / width, h / height
    x0, y0 = max(0, math.floor(box[0] * sx)), max(0, math.floor(box[1] * sy))
    x1, y1 = min(w, math.ceil(box[2] * sx)), min(h, math.ceil(box[3] * sy))
    v = depth_m[y0:y1, x0:x1].ravel()
    return v[v > 0]


def nearest_cluster(v, gap=GAP_M, share=SHARE):
    s = np.sort(v)
    need = max(2, math.ceil(share * len(s)))
    for g in np.split(s, np.flatnonzero(np.diff(s) > gap) + 1):
        if len(g) >= need:
            return float(np.median(g))
    return float(np.median(s))


ESTIMATORS = {
    "median": lambda v: float(np.median(v)),
    "nearest cluster": nearest_cluster,
    "25th percentile": lambda v: float(np.percentile(v, 25)),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sets", nargs="+", help="image set folders (handover sim images --out)")
    ap.add_argument("--every", type=int, default=1, help="every K-th frame of each set")
    ap.add_argument("--truth", action="store_true", help="the labelled boxes instead of the SSD's")
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "fingertip_ssd.onnx"))
    ap.add_argument("--config", default=os.path.join(ROOT, "config.toml"))
    args = ap.parse_args()

    if not args.truth:
        import onnxruntime as ort

        sys.path.insert(0, HERE)
        from train_ssd import detect, normalise_u8

        card = json.load(open(os.path.splitext(args.model)[0] + ".json"))
        anchors = np.array(card["anchors"], np.float32)
        sess = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
        threshold = 0.5

    print("| set | boxes | tips | estimator | within 2 cm | over 10 cm too far | over 2 cm too near |")
    print("|---|---|---|---|---|---|---|")
    for folder in args.sets:
        rows = list(csv.DictReader(open(os.path.join(folder, "index.csv"))))[:: args.every]
        errors = {k: [] for k in ESTIMATORS}
        n_tips = 0
        for r in rows:
            if r["thumb_z"] == "":
                continue
            name = r["name"]
            img = Image.open(os.path.join(folder, "images", name + ".png")).convert("RGB")
            width, height = img.size
            fx, fy, cx, cy = intrinsics(args.config, width, height)
            if args.truth:
                boxes = []
                for o in ET.parse(os.path.join(folder, "images", name + ".xml")).getroot().findall("object"):
                    label = o.find("name").text
                    if label != "object":
                        bb = o.find("bndbox")
                        boxes.append((label, [float(bb.find(k).text) for k in ("xmin", "ymin", "xmax", "ymax")]))
            else:
                out = sess.run(None, {"image": normalise_u8(np.asarray(img)[None])})
                dets = detect(out[0][0], out[1][0], anchors, threshold, width, height)[:12]
                boxes = [({1: "thumb_tip", 2: "finger_tip"}[c], b) for c, _, b in dets if c != 3]
            if not boxes:
                continue
            depth_m = np.asarray(Image.open(os.path.join(folder, "depth", name + ".png"))).astype(np.float32) / 1000
            for tip in TIPS:
                x, y, z = (float(r[f"{tip}_{a}"]) for a in "xyz")
                u, v = fx * x / z + cx, fy * y / z + cy
                label = "thumb_tip" if tip == "thumb" else "finger_tip"
                near = [(abs((b[0] + b[2]) / 2 - u) + abs((b[1] + b[3]) / 2 - v), b) for k, b in boxes if k == label]
                if not near:
                    continue
                dist, box = min(near, key=lambda t: t[0])
                if dist > MATCH_PX:
                    continue
                vals = readings(depth_m, box, width, height)
                if len(vals) == 0:
                    continue
                n_tips += 1
                for k, f in ESTIMATORS.items():
                    errors[k].append(f(vals) - z)
        for k, e in errors.items():
            e = np.array(e)
            print(
                f"| {os.path.basename(folder.rstrip('/'))} | {'labelled' if args.truth else 'SSD'} | {n_tips} | {k} "
                f"| {np.mean(np.abs(e) <= 0.02):.1%} | {np.mean(e > 0.10):.1%} | {np.mean(e < -0.02):.1%} |"
            )


if __name__ == "__main__":
    main()
