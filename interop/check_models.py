#!/usr/bin/env python3
"""Re-checks each shipped model against its golden fixture with ONNX Runtime.

For every tests/fixtures/*_golden.json: the model's sha256 matches the
fixture and the model card, and ONNX Runtime (single thread) on the card's
normalised inputs gives the fixture's outputs within its tolerance. The Rust
test suite checks tract against the same fixtures, so both runtimes agree.
The card's "kind" says what the fixture holds:
  torque-cnn  raw torque windows (N·m) and the model's probabilities;
  ssd         RGB images (uint8, base64) and/or the exact model input, the raw
              "boxes" and "scores" outputs, and the reference detections
              (softmax, per-class NMS) in camera pixels, re-derived here.
numpy and onnxruntime only (no PNG decoding: the fixture stores the pixels).
"""

import base64
import glob
import hashlib
import json
import os
import sys

import numpy as np
import onnxruntime as ort


def normalise(x, card):
    # The controller's float32 arithmetic: x * (1/std) + (-mean/std).
    mean = np.array(card["normalisation"]["mean_nm"], np.float64)
    std = np.array(card["normalisation"]["std_nm"], np.float64)
    scale = (1.0 / std).astype(np.float32)
    offset = (-mean / std).astype(np.float32)
    return x * scale[None, :, None] + offset[None, :, None]


def check_torque(path, golden, card, sess):
    name = sess.get_inputs()[0].name
    worst = 0.0
    for i, case in enumerate(golden["cases"]):
        x = np.array(case["torques_nm"], np.float32)[None]
        got = sess.run(None, {name: normalise(x, card)})[0][0]
        want = np.array(case["probabilities"], np.float32)
        diff = float(np.abs(got - want).max())
        worst = max(worst, diff)
        if diff > golden["tolerance"]:
            sys.exit(f"{path}: case {i} ({case['label']}): onnxruntime {got} vs golden {want}")
    return worst


def f32(b64, shape):
    return np.frombuffer(base64.b64decode(b64), "<f4").reshape(shape)


def ssd_input(case, card):
    shape = card["input"]["shape"]
    if "input_b64" in case:
        return f32(case["input_b64"], shape)
    _, c, h, w = shape
    rgb = np.frombuffer(base64.b64decode(case["image_rgb_b64"]), np.uint8).reshape(h, w, c)
    mean = np.array(card["input"]["mean"], np.float32)
    std = np.array(card["input"]["std"], np.float32)
    x = (rgb.astype(np.float32) / np.float32(255.0) - mean) / std
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def ssd_detections(boxes, logits, card, dec):
    """The contract's decoding: softmax, center_size boxes, per-class score threshold and NMS."""
    a = np.array(card["anchors"], np.float32)
    v = np.array(card["variances"], np.float32)
    z = np.exp(logits - logits.max(1, keepdims=True))
    p = z / z.sum(1, keepdims=True)
    cx = a[:, 0] + boxes[:, 0] * v[0] * a[:, 2]
    cy = a[:, 1] + boxes[:, 1] * v[1] * a[:, 3]
    w = a[:, 2] * np.exp(boxes[:, 2] * v[2])
    h = a[:, 3] * np.exp(boxes[:, 3] * v[3])
    sw, sh = card["source_image"]["width"], card["source_image"]["height"]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1) * np.array([sw, sh, sw, sh], np.float32)
    out = []
    for c in range(1, p.shape[1]):
        idx = np.flatnonzero(p[:, c] >= dec["score_threshold"])
        idx = idx[np.argsort(-p[idx, c], kind="stable")[: dec["top_k_per_class"]]]
        b = xyxy[idx]
        area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
        alive = np.ones(len(idx), bool)
        for k in range(len(idx)):
            if not alive[k]:
                continue
            out.append((card["classes"][c], float(p[idx[k], c]), b[k]))
            inter = np.clip(np.minimum(b[k, 2:], b[:, 2:]) - np.maximum(b[k, :2], b[:, :2]), 0, None).prod(1)
            iou = inter / (area[k] + area - inter + 1e-12)
            alive &= iou <= dec["nms_iou"]
            alive[k] = False
    return sorted(out, key=lambda d: -d[1])


def check_ssd(path, golden, card, sess):
    _, n_anchors, n_classes = card["outputs"]["scores"]["shape"]
    tol = golden["tolerance"]
    worst = 0.0
    for i, case in enumerate(golden["cases"]):
        boxes, scores = sess.run(["boxes", "scores"], {card["input"]["name"]: ssd_input(case, card)})
        want_b = f32(case["boxes_b64"], (1, n_anchors, 4))
        want_s = f32(case["scores_b64"], (1, n_anchors, n_classes))
        diff = max(float(np.abs(boxes - want_b).max()), float(np.abs(scores - want_s).max()))
        worst = max(worst, diff)
        if diff > tol:
            sys.exit(f"{path}: case {i} ({case.get('name')}): onnxruntime outputs differ by {diff}")
        got = ssd_detections(boxes[0], scores[0], card, golden["decoding"])
        want = case["detections"]
        if len(got) != len(want):
            sys.exit(f"{path}: case {i}: {len(got)} detections, golden {len(want)}")
        for (c, s, b), d in zip(got, want):
            if c != d["class"] or abs(s - d["score"]) > tol or np.abs(b - np.array(d["box_px"])).max() > 1e-2:
                sys.exit(f"{path}: case {i}: detection {c} {s} {b.tolist()} vs golden {d}")
    return worst


def main(root):
    fixtures = sorted(glob.glob(os.path.join(root, "tests", "fixtures", "*_golden.json")))
    if not fixtures:
        sys.exit("check_models: no golden fixtures found")
    for path in fixtures:
        golden = json.load(open(path))
        model = os.path.join(root, "models", golden["model"])
        card = json.load(open(os.path.splitext(model)[0] + ".json"))
        sha = hashlib.sha256(open(model, "rb").read()).hexdigest()
        if not (sha == golden["sha256"] == card["sha256"]):
            sys.exit(f"{model}: sha256 {sha}, fixture {golden['sha256']}, card {card['sha256']}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
        kind = card.get("kind", "torque-cnn")
        if kind == "torque-cnn":
            worst = check_torque(path, golden, card, sess)
        elif kind == "ssd":
            worst = check_ssd(path, golden, card, sess)
        else:
            sys.exit(f"{model}: unknown model kind {kind!r}")
        print(f"{os.path.relpath(model, root)}: {len(golden['cases'])} golden cases ({kind}), "
              f"max |diff| {worst:.2e} (onnxruntime {ort.__version__})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
