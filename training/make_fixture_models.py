#!/usr/bin/env python3
"""Builds the torque fixture models: the paper's CNN shape with hand-set weights.

The fixture stands in for the trained torque CNN until the training pipeline
(issue 5) ships one. It has the paper's layout -- three blocks of Conv1d
(kernel 3, 64 filters) + BatchNorm + ReLU, global average pooling and a
softmax over the six actions -- but its weights are set by hand, not learnt:

* block 1 splits each normalised joint torque x_j into relu(x_j) and
  relu(-x_j) (channels 2j and 2j+1); blocks 2 and 3 pass channels through;
* global average pooling then gives the window mean of each part, and
  mean(relu(x)) - mean(relu(-x)) = mean(x);
* the classifier is a nearest-template rule on the window-mean torque:
  logit_c = k * (mean(x) . D_c - |D_c|^2 / 2), D_no-action = 0.

The templates D_c are the directions the built-in scripted source
(src/sources/scripted.rs) pushes the torques in; keep the two tables equal.

Writes models/torque_fixture.onnx (+ .json model card) and, for the start-up
refusal tests, tests/fixtures/torque_window20.onnx (input [1, 7, 20]) and
tests/fixtures/torque_5class.onnx (five outputs), each with its card.

Deterministic: the same onnx/numpy versions write the same bytes.
Run: python training/make_fixture_models.py   (requirements-fixtures.txt)
"""

import hashlib
import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CLASSES = ["pull", "pull-up", "push", "bump", "hold", "no-action"]
JOINTS = 7
FILTERS = 64
# Per-joint normalisation (N·m): the scripted source's baseline (roughly the
# gravity load at the Gen3 presenting pose) and scale.
MEAN_NM = [0.0, -12.0, 0.5, 6.0, 0.1, 1.5, 0.0]
STD_NM = [1.0, 1.5, 0.8, 1.2, 0.5, 0.5, 0.3]
# Directions of each action in normalised units (see src/sources/scripted.rs).
TEMPLATES = {
    "pull": [0.0, 2.0, 0.0, -1.0, 0.0, 1.0, 0.0],
    "pull-up": [0.0, 2.0, 0.0, -2.5, 0.0, 0.0, 1.0],
    "push": [0.0, -2.0, 0.0, 1.0, 0.0, -1.0, 0.0],
    "bump": [2.0, 0.0, 1.5, 0.0, 1.0, 0.0, 0.0],
    "hold": [0.0, 0.0, 0.0, -1.5, 0.0, -1.0, 1.0],
    "no-action": [0.0] * JOINTS,
}
LOGIT_SCALE = 4.0
OPSET = 17


def conv_block(nodes, inits, x, c_in, i, w):
    """Conv1d(k=3, pad 1) + BatchNorm (identity statistics) + ReLU."""
    b = np.zeros(FILTERS, np.float32)
    inits += [numpy_helper.from_array(w, f"conv{i}.weight"), numpy_helper.from_array(b, f"conv{i}.bias")]
    nodes.append(helper.make_node("Conv", [x, f"conv{i}.weight", f"conv{i}.bias"], [f"conv{i}"],
                                  kernel_shape=[3], pads=[1, 1], strides=[1], name=f"conv{i}"))
    for name, val in (("scale", 1.0), ("bias", 0.0), ("mean", 0.0), ("var", 1.0)):
        inits.append(numpy_helper.from_array(np.full(FILTERS, val, np.float32), f"bn{i}.{name}"))
    nodes.append(helper.make_node("BatchNormalization",
                                  [f"conv{i}", f"bn{i}.scale", f"bn{i}.bias", f"bn{i}.mean", f"bn{i}.var"],
                                  [f"bn{i}"], epsilon=1e-5, name=f"bn{i}"))
    nodes.append(helper.make_node("Relu", [f"bn{i}"], [f"relu{i}"], name=f"relu{i}"))
    return f"relu{i}"


def build(window, classes):
    nodes, inits = [], []
    w1 = np.zeros((FILTERS, JOINTS, 3), np.float32)
    for j in range(JOINTS):
        w1[2 * j, j, 1] = 1.0
        w1[2 * j + 1, j, 1] = -1.0
    ident = np.zeros((FILTERS, FILTERS, 3), np.float32)
    for c in range(FILTERS):
        ident[c, c, 1] = 1.0
    x = conv_block(nodes, inits, "torques", JOINTS, 1, w1)
    x = conv_block(nodes, inits, x, FILTERS, 2, ident)
    x = conv_block(nodes, inits, x, FILTERS, 3, ident)
    nodes.append(helper.make_node("GlobalAveragePool", [x], ["gap"], name="gap"))
    nodes.append(helper.make_node("Flatten", ["gap"], ["features"], axis=1, name="flatten"))

    fc_w = np.zeros((FILTERS, len(classes)), np.float32)
    fc_b = np.zeros(len(classes), np.float32)
    for k, name in enumerate(classes):
        d = np.array(TEMPLATES[name], np.float32)
        for j in range(JOINTS):
            fc_w[2 * j, k] = LOGIT_SCALE * d[j]
            fc_w[2 * j + 1, k] = -LOGIT_SCALE * d[j]
        fc_b[k] = -LOGIT_SCALE * float(d @ d) / 2.0
    inits += [numpy_helper.from_array(fc_w, "fc.weight"), numpy_helper.from_array(fc_b, "fc.bias")]
    nodes.append(helper.make_node("Gemm", ["features", "fc.weight", "fc.bias"], ["logits"], name="fc"))
    nodes.append(helper.make_node("Softmax", ["logits"], ["probabilities"], axis=1, name="softmax"))

    graph = helper.make_graph(
        nodes, "torque_cnn_fixture",
        [helper.make_tensor_value_info("torques", TensorProto.FLOAT, [1, JOINTS, window])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, [1, len(classes)])],
        inits)
    model = helper.make_model(graph, producer_name="handover/training/make_fixture_models.py",
                              opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def card(window, classes, note):
    return {
        "name": "torque_fixture",
        "kind": "torque-cnn",
        "description": "Hand-set template matcher in the paper's CNN layout (not trained). " + note,
        "input": {"name": "torques", "shape": [1, JOINTS, window], "layout": "batch, joint, time",
                  "rate_hz": 40.0, "units": "N·m, normalised per joint as (x - mean) / std"},
        "output": {"name": "probabilities", "shape": [1, len(classes)], "kind": "probabilities"},
        "classes": classes,
        "normalisation": {"mean_nm": MEAN_NM, "std_nm": STD_NM},
        "data": "none: weights are set by hand from the scripted source's action templates",
        "metrics": "classifies the scripted source's noiseless templates at full amplitude with p > 0.99 "
                   "(checked by the Rust test torque::classifier::tests)",
        "command": "python training/make_fixture_models.py",
    }


def write(model, card_obj, path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    data = model.SerializeToString(deterministic=True)
    with open(path, "wb") as f:
        f.write(data)
    # The controller refuses a model whose bytes do not match its card.
    card_obj = {"sha256": hashlib.sha256(data).hexdigest(), **card_obj}
    with open(path[: -len(".onnx")] + ".json", "w") as f:
        json.dump(card_obj, f, indent=2, ensure_ascii=False)
        f.write("\n")
    print("wrote", path)


def main():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    write(build(40, CLASSES), card(40, CLASSES, "Serves the scripted source (sources.kind = \"scripted\") and the tests."),
          os.path.join(root, "models", "torque_fixture.onnx"))
    write(build(20, CLASSES), card(20, CLASSES, "Test fixture: a 20-sample window, refused by the 40-sample config."),
          os.path.join(root, "tests", "fixtures", "torque_window20.onnx"))
    five = CLASSES[:5]
    write(build(40, five), card(40, five, "Test fixture: five classes, refused."),
          os.path.join(root, "tests", "fixtures", "torque_5class.onnx"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
