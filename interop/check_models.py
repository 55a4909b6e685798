#!/usr/bin/env python3
"""Re-checks each shipped model against its golden fixture with ONNX Runtime.

For every tests/fixtures/*_golden.json: the model's sha256 matches the
fixture and the model card, and ONNX Runtime (single thread) on the card's
normalised inputs gives the fixture's outputs within its tolerance. The Rust
test suite checks tract against the same fixtures, so both runtimes agree.
"""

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
        print(f"{os.path.relpath(model, root)}: {len(golden['cases'])} golden cases, "
              f"max |diff| {worst:.2e} (onnxruntime {ort.__version__})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
