"""Converts MediaPipe's hand_landmark_lite.tflite to ONNX and checks the
conversion against TensorFlow Lite's own interpreter (training/landmarks/setup.sh).

The check runs both on the same inputs -- seeded noise, flat images and, when
given, a real photograph (letterboxed to 224x224) -- and fails when any
landmark moves by more than --tol-px or the hand-presence score by more than
--tol-score. The card (JSON) beside the ONNX records the file's sha256 (the
controller refuses a model whose bytes differ), where it came from, and what
the check measured.

    python convert.py --tflite T --out models/hand_landmark_lite.onnx [--photo P] [--wheel W]
"""

import argparse
import hashlib
import json
import logging
import os
import sys

import numpy as np
import onnxruntime as ort
import tflite2onnx
from PIL import Image
from tflite_runtime.interpreter import Interpreter

SIDE = 224
TIPS = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "little": 20}


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def letterbox(path):
    """The photo centred on a black square, resized to 224x224, NHWC in [0, 1]."""
    img = Image.open(path).convert("RGB")
    side = max(img.size)
    sq = Image.new("RGB", (side, side))
    sq.paste(img, ((side - img.size[0]) // 2, (side - img.size[1]) // 2))
    return np.asarray(sq.resize((SIDE, SIDE), Image.BILINEAR), np.float32)[None] / 255.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tflite", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--photo", help="a real photograph of a hand for the check")
    ap.add_argument("--wheel", help="the wheel the .tflite came from (recorded in the card)")
    ap.add_argument("--member", default="mediapipe/modules/hand_landmark/hand_landmark_lite.tflite")
    ap.add_argument("--tol-px", type=float, default=0.05)
    ap.add_argument("--tol-score", type=float, default=1e-4)
    args = ap.parse_args()

    tmp = args.out + ".tmp"
    # It warns once per float16 tensor (the file's weights are float16 and
    # come out dequantised); the check below is what tells.
    logging.getLogger("tflite2onnx").setLevel(logging.ERROR)
    tflite2onnx.convert(args.tflite, tmp)

    ref = Interpreter(args.tflite)
    ref.allocate_tensors()
    inp = ref.get_input_details()[0]
    outs = ref.get_output_details()
    sess = ort.InferenceSession(tmp)
    names = [o.name for o in sess.get_outputs()]
    if [tuple(i.shape) for i in sess.get_inputs()] != [(1, 3, SIDE, SIDE)] or len(names) != 4:
        sys.exit(f"unexpected converted interface: {sess.get_inputs()} -> {names}")

    rng = np.random.default_rng(7)
    inputs = [("noise", rng.random((1, SIDE, SIDE, 3), dtype=np.float32)),
              ("grey", np.full((1, SIDE, SIDE, 3), 0.5, np.float32))]
    if args.photo:
        inputs.append((os.path.basename(args.photo), letterbox(args.photo)))
    worst_px, worst_score, photo = 0.0, 0.0, None
    for name, x in inputs:
        ref.set_tensor(inp["index"], x)
        ref.invoke()
        want = {o["name"]: ref.get_tensor(o["index"]) for o in outs}
        got = dict(zip(names, sess.run(None, {sess.get_inputs()[0].name: x.transpose(0, 3, 1, 2).copy()})))
        px = float(np.abs(want["Identity"] - got["Identity"]).reshape(21, 3)[:, :2].max())
        score = float(abs(want["Identity_1"] - got["Identity_1"]).max())
        worst_px, worst_score = max(worst_px, px), max(worst_score, score)
        print(f"  {name}: landmarks within {px:.5f} px, presence {float(got['Identity_1'][0, 0]):.4f} "
              f"(TFLite {float(want['Identity_1'][0, 0]):.4f}, diff {score:.2e})")
        if name not in ("noise", "grey"):
            lm = got["Identity"].reshape(21, 3)
            photo = {"file": name, "presence": round(float(got["Identity_1"][0, 0]), 4),
                     "tips_224px": {k: [round(float(v), 1) for v in lm[i, :2]] for k, i in TIPS.items()}}
    if worst_px > args.tol_px or worst_score > args.tol_score:
        os.remove(tmp)
        sys.exit(f"conversion differs from TFLite: {worst_px:.4f} px (tolerance {args.tol_px}), "
                 f"presence {worst_score:.2e} (tolerance {args.tol_score})")
    os.replace(tmp, args.out)
    card = {
        "model": "hand_landmark_lite",
        "license": "Apache-2.0 (Google's MediaPipe; the weights are not the project's and are not committed)",
        "sha256": sha256(args.out),
        "source": {
            "wheel": os.path.basename(args.wheel) if args.wheel else None,
            "wheel_sha256": sha256(args.wheel) if args.wheel else None,
            "member": args.member,
            "tflite_sha256": sha256(args.tflite),
        },
        "converter": "tflite2onnx " + tflite2onnx.__version__,
        "input": {"name": sess.get_inputs()[0].name, "shape": [1, 3, SIDE, SIDE], "layout": "NCHW RGB",
                  "range": [0.0, 1.0]},
        "outputs": {"Identity": "21 landmarks x (x, y, z), x and y in input pixels (0..224)",
                    "Identity_1": "hand presence, a probability (sigmoid applied)",
                    "Identity_2": "handedness score",
                    "Identity_3": "21 world landmarks (m)"},
        "fingertips": TIPS,
        "verification": {"reference": "tflite-runtime " + "2.14.0", "inputs": [n for n, _ in inputs],
                         "max_landmark_diff_px": worst_px, "max_presence_diff": worst_score, "photo": photo},
    }
    with open(os.path.splitext(args.out)[0] + ".json", "w") as f:
        json.dump(card, f, indent=2)
        f.write("\n")
    print(f"{args.out}: sha256 {card['sha256']}; conversion matches TFLite within {worst_px:.5f} px")


if __name__ == "__main__":
    main()
