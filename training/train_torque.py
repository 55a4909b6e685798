#!/usr/bin/env python3
"""Trains the paper's torque CNN on simulated (or a lab's recorded) windows and exports it to ONNX.

Architecture, as the paper: input 7 channels x 40 samples (1 s at 40 Hz); three
blocks of Conv1d(kernel 3, 64 filters, "same" padding) + BatchNorm + ReLU;
global average pooling; a linear layer and a softmax over pull, pull-up,
push, bump, hold, no-action. Per-channel normalisation (x - mean) / std is
fitted on the training windows and shipped in the model card, where the Rust
side applies it before the model.

Input features (--features, written into the card): `task-wrench-v1`, the
receiver's wrench at the object in the object's frame as the controller
computes it (src/torque/features.rs: force away/up/side in N, moments in
N·m, the torque no wrench at the object explains), pose- and
object-independent; or `raw-torque`, the 7 joint torques (the old model).

Data: the folders `handover sim windows` writes (windows.npy float32
[N, 7, 40] + labels.csv with kind, subject, label_index). Training
uses the collection subjects but `--val-subjects`, which are held out for
model selection; the evaluation folder (30 other subjects) is only scored.

Outputs (next to --out): NAME.onnx, NAME.json (the card the controller
reads), NAME.md (for people), and the golden fixture
tests/fixtures/NAME_golden.json: a few raw windows with ONNX Runtime's
probabilities, which a Rust test and .ci/run's interop check compare against.

Deterministic on one machine: seeded, single-threaded, deterministic kernels.
Run: training/make_models.sh (it generates the data first).
"""

import argparse
import csv
import datetime
import hashlib
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np
import torch
from torch import nn

CLASSES = ["pull", "pull-up", "push", "bump", "hold", "no-action"]
RELEASE = {"pull", "pull-up", "hold"}
JOINTS = 7
FILTERS = 64
OPSET = 17


class TorqueCNN(nn.Module):
    def __init__(self):
        super().__init__()
        blocks = []
        c_in = JOINTS
        for _ in range(3):
            blocks += [nn.Conv1d(c_in, FILTERS, 3, padding=1), nn.BatchNorm1d(FILTERS), nn.ReLU()]
            c_in = FILTERS
        self.features = nn.Sequential(*blocks)
        self.head = nn.Linear(FILTERS, len(CLASSES))

    def forward(self, x):  # logits
        return self.head(self.features(x).mean(dim=2))


class Exported(nn.Module):
    """What ships: the trained network with its softmax (output = probabilities)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, torques):
        return torch.softmax(self.net(torques), dim=1)


def load(folder):
    x = np.load(os.path.join(folder, "windows.npy"))
    with open(os.path.join(folder, "labels.csv")) as f:
        rows = list(csv.DictReader(f))
    if x.ndim != 3 or x.shape[0] != len(rows) or x.shape[1] != JOINTS:
        sys.exit(f"{folder}: windows.npy shape {x.shape} does not match labels.csv ({len(rows)} rows)")
    y = np.array([int(r["label_index"]) for r in rows], np.int64)
    kind = np.array([r["kind"] for r in rows])
    subject = np.array([r["subject"] for r in rows])
    return x.astype(np.float32), y, kind, subject


def normalise(x, mean, std):
    # The same float32 arithmetic as the Rust side: x * (1/std) + (-mean/std).
    scale = (1.0 / std).astype(np.float32)
    offset = (-mean / std).astype(np.float32)
    return x * scale[None, :, None] + offset[None, :, None]


def confusion(y_true, y_pred):
    m = np.zeros((len(CLASSES), len(CLASSES)), np.int64)
    for t, p in zip(y_true, y_pred):
        m[t, p] += 1
    return m


def predict(net, x, batch=4096):
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            out.append(torch.softmax(net(torch.from_numpy(x[i : i + batch])), dim=1).numpy())
    return np.concatenate(out)


def metrics(probs, y, threshold):
    pred = probs.argmax(1)
    m = confusion(y, pred)
    per_class = {c: float(m[i, i] / max(1, m[i].sum())) for i, c in enumerate(CLASSES)}
    release_idx = [CLASSES.index(c) for c in RELEASE]
    hold_rows = np.isin(y, [i for i, c in enumerate(CLASSES) if c not in RELEASE])
    # The safety figure: windows of a non-receiving action that the FSM would
    # take as confident release evidence (release class above the threshold).
    unsafe = (probs[hold_rows][:, release_idx].max(1) >= threshold).sum()
    return {
        "windows": int(len(y)),
        "accuracy": float((pred == y).mean()),
        "per_class_accuracy": per_class,
        "confusion": {"rows_true_cols_predicted": CLASSES, "counts": m.tolist()},
        "non_receiving_windows_confident_release": int(unsafe),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", required=True, help="collection windows folder")
    ap.add_argument("--eval", required=True, help="evaluation windows folder (scored only)")
    ap.add_argument("--out", required=True, help="models/NAME.onnx")
    ap.add_argument("--golden", required=True, help="tests/fixtures/NAME_golden.json")
    ap.add_argument("--val-subjects", default="collection-08,collection-09")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--threshold", type=float, default=0.8, help="fusion.release_threshold, for the safety figure")
    ap.add_argument("--command", default="", help="the command that made the data (for the card)")
    ap.add_argument("--features", default="task-wrench-v1", choices=["task-wrench-v1", "raw-torque"])
    ap.add_argument("--extra-eval", action="append", default=[], metavar="NAME=DIR",
                    help="another windows folder to score (e.g. the shifted world), in the card's metrics")
    ap.add_argument("--leave-factor-out", action="append", default=[], metavar="JSON",
                    help="a leave-factor-out result (training/leave_factor_out.py) for the card")
    ap.add_argument("--bias", type=float, default=0.3, help="per-window bias augmentation, +-this (input units)")
    ap.add_argument("--bias-noise-k", type=float, default=0.0,
                    help="scale each window's bias to this many of its own noise standard deviations, "
                         "at most --bias (a baseline's error grows with the sensor's noise; 0: --bias always)")
    ap.add_argument("--rough", type=float, default=1.0,
                    help="scale of the drift, sinusoid and spike augmentation (input units; 0: none)")
    ap.add_argument("--describe", default=None, metavar="FACTOR:TRAINED:SCORED", help="names a --no-export run")
    ap.add_argument("--no-export", action="store_true",
                    help="train and score only; print the metrics as JSON (leave-factor-out runs)")
    a = ap.parse_args()

    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    torch.set_num_threads(2)
    torch.use_deterministic_algorithms(True)
    t0 = time.time()

    x, y, kind, subject = load(a.train)
    ex, ey, ekind, _ = load(a.eval)
    window = x.shape[2]
    val_subjects = set(a.val_subjects.split(","))
    val = np.isin(subject, list(val_subjects))
    if not val.any() or val.all():
        sys.exit(f"--val-subjects {a.val_subjects}: must hold out some but not all subjects")
    mean = x[~val].mean(axis=(0, 2)).astype(np.float64)
    std = x[~val].std(axis=(0, 2)).astype(np.float64)
    std = np.maximum(std, 0.05)
    xn, exn = normalise(x, mean, std), normalise(ex, mean, std)
    xt, yt = xn[~val], y[~val]
    xv, yv = xn[val], y[val]

    net = TorqueCNN()
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=a.epochs * (len(xt) // a.batch + 1))
    counts = np.bincount(yt, minlength=len(CLASSES))
    weights = torch.tensor(counts.sum() / (len(CLASSES) * np.maximum(counts, 1)), dtype=torch.float32)
    loss_fn = nn.CrossEntropyLoss(weight=weights)
    gen = torch.Generator().manual_seed(a.seed)
    xt_t, yt_t = torch.from_numpy(xt), torch.from_numpy(yt)
    inv_std = torch.tensor(1.0 / std, dtype=torch.float32)[None, :, None]
    best = (-1.0, None, -1)
    for epoch in range(a.epochs):
        net.train()
        perm = torch.randperm(len(xt), generator=gen)
        total = 0.0
        for i in range(0, len(xt), a.batch):
            idx = perm[i : i + a.batch]
            xb = xt_t[idx]
            # Augmentation in the input's units, then normalised: a per-window
            # bias (+-0.3), extra noise, and (--rough) what a real sensor adds
            # beyond the simulator's draw: a drift ramp across the window, a
            # sinusoid (an aliased structural mode) and heavy-tailed spikes.
            n, _, w = xb.shape
            bias = a.bias
            if a.bias_noise_k > 0:
                # The white noise of each channel from its first differences.
                sigma = (xb[:, :, 1:] - xb[:, :, :-1]).std(dim=2, keepdim=True) / 2**0.5
                bias = torch.clamp(a.bias_noise_k * sigma, max=a.bias)
            aug = (torch.rand(n, JOINTS, 1, generator=gen) * 2 - 1) * bias + torch.randn(xb.shape, generator=gen) * 0.02
            if a.rough:
                ramp = torch.linspace(-0.5, 0.5, w)[None, None, :]
                aug = aug + (torch.rand(n, JOINTS, 1, generator=gen) * 2 - 1) * a.rough * ramp
                phase = torch.rand(n, 1, 1, generator=gen) * 6.2832
                freq = torch.rand(n, 1, 1, generator=gen) * 0.5 * 6.2832  # cycles per sample, up to Nyquist
                amp = torch.rand(n, JOINTS, 1, generator=gen) * a.rough * 0.5
                aug = aug + amp * torch.sin(freq * torch.arange(w)[None, None, :] + phase)
                spikes = (torch.rand(xb.shape, generator=gen) < 0.02).float()
                aug = aug + spikes * torch.randn(xb.shape, generator=gen) * a.rough
            logits = net(xb + aug * inv_std)
            loss = loss_fn(logits, yt_t[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        vp = predict(net, xv)
        acc = float((vp.argmax(1) == yv).mean())
        print(f"epoch {epoch + 1:2d}/{a.epochs}: loss {total / len(xt):.4f}, held-out subjects accuracy {acc:.4f}")
        if acc > best[0]:
            best = (acc, {k: v.clone() for k, v in net.state_dict().items()}, epoch + 1)
    net.load_state_dict(best[1])
    net.eval()
    train_s = time.time() - t0

    report = {
        "held_out_collection_subjects": metrics(predict(net, xv), yv, a.threshold),
        "evaluation_subjects_paper_windows": metrics(predict(net, exn[ekind == "paper"]), ey[ekind == "paper"], a.threshold),
        "evaluation_subjects_all_windows": metrics(predict(net, exn), ey, a.threshold),
    }
    for spec in a.extra_eval:
        name, folder = spec.split("=", 1)
        xx, xy, xkind, _ = load(folder)
        xxn = normalise(xx, mean, std)
        report[f"{name}_paper_windows"] = metrics(predict(net, xxn[xkind == "paper"]), xy[xkind == "paper"], a.threshold)
        report[f"{name}_all_windows"] = metrics(predict(net, xxn), xy, a.threshold)
    if a.no_export:
        factor, trained_on, scored_on = (a.describe or "::").split(":", 2)
        print(json.dumps({"factor": factor, "trained_on": trained_on, "scored_on": scored_on,
                          "command": a.command, "metrics": report}))
        return

    out = a.out
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    dummy = torch.zeros(1, JOINTS, window)
    exported = Exported(net).eval()
    torch.onnx.export(exported, (dummy,), out, input_names=["torques"], output_names=["probabilities"],
                      opset_version=OPSET, dynamo=False)
    sha = hashlib.sha256(open(out, "rb").read()).hexdigest()

    # Golden fixture: raw windows (N·m) of every class from the evaluation set,
    # ONNX Runtime's probabilities on their normalised form.
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(out, so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(a.seed)
    pick = [int(rng.choice(np.flatnonzero((ey == c) & (ekind == "paper")))) for c in range(len(CLASSES))]
    pick += [int(i) for i in rng.choice(np.flatnonzero(ekind == "context"), 4, replace=False)]
    golden = []
    max_diff = 0.0
    for i in pick:
        raw = ex[i : i + 1]
        p_ort = sess.run(None, {"torques": normalise(raw, mean, std)})[0]
        with torch.no_grad():
            p_torch = exported(torch.from_numpy(normalise(raw, mean, std))).numpy()
        max_diff = max(max_diff, float(np.abs(p_ort - p_torch).max()))
        golden.append({"label": CLASSES[ey[i]], "torques_nm": raw[0].tolist(), "probabilities": p_ort[0].tolist()})
    if max_diff > 1e-4:
        sys.exit(f"ONNX Runtime and torch disagree by {max_diff}")
    os.makedirs(os.path.dirname(a.golden), exist_ok=True)
    with open(a.golden, "w") as f:
        json.dump({"model": os.path.basename(out), "sha256": sha, "tolerance": 1e-4,
                   "onnxruntime": ort.__version__, "cases": golden}, f)
        f.write("\n")

    name = os.path.splitext(os.path.basename(out))[0]
    card = {
        "name": name,
        "kind": "torque-cnn",
        "description": "The paper's torque CNN (3 x Conv1d(k3, 64) + BatchNorm + ReLU, global average pooling, "
                       "softmax), trained on the simulator's collection subjects across the training world "
                       "(poses, objects, sensor models).",
        "sha256": sha,
        "features": a.features,
        "input": {"name": "torques", "shape": [1, JOINTS, window],
                  "layout": "batch, channel, time",
                  "channels": (["force_away", "force_up", "force_side", "moment_away", "moment_up", "moment_side",
                                "unexplained"] if a.features == "task-wrench-v1" else
                               [f"joint_{j + 1}" for j in range(JOINTS)]),
                  "rate_hz": 40.0,
                  "units": ("N and N·m (src/torque/features.rs), normalised per channel as (x - mean) / std"
                            if a.features == "task-wrench-v1" else "N·m, normalised per joint as (x - mean) / std")},
        "output": {"name": "probabilities", "shape": [1, len(CLASSES)], "kind": "probabilities"},
        "classes": CLASSES,
        "normalisation": {"mean_nm": mean.tolist(), "std_nm": std.tolist()},
        "data": {
            "train": os.path.relpath(a.train), "evaluation": os.path.relpath(a.eval),
            "command": a.command,
            "train_windows": int((~val).sum()), "held_out_windows": int(val.sum()),
            "held_out_subjects": sorted(val_subjects), "evaluation_windows": int(len(ey)),
        },
        "training": {
            "epochs": a.epochs, "best_epoch": best[2], "batch": a.batch, "lr": a.lr, "seed": a.seed,
            "augmentation": (f"per-window channel bias U(-{a.bias}, {a.bias})" if not a.bias_noise_k else
                             f"per-window channel bias U(-b, b), b = min({a.bias}, {a.bias_noise_k} x the "
                             f"channel's noise sigma in the window)") + ", noise N(0, 0.02)"
                            + (f"; drift ramp U(-1, 1) x {a.rough} across the window, a sinusoid of any frequency "
                               f"up to {a.rough / 2}, 2 % spikes N(0, {a.rough})" if a.rough else "")
                            + " (input units)",
            "class_weights": weights.tolist(), "seconds": round(train_s, 1),
            "torch": torch.__version__, "onnx_opset": OPSET, "machine": platform.machine(),
        },
        "metrics": report,
        "leave_factor_out": [json.load(open(p)) for p in a.leave_factor_out],
        "golden": {"file": os.path.relpath(a.golden), "onnxruntime_vs_torch_max_abs_diff": max_diff},
    }
    with open(os.path.splitext(out)[0] + ".json", "w") as f:
        json.dump(card, f, indent=2, ensure_ascii=False)
        f.write("\n")
    write_markdown(os.path.splitext(out)[0] + ".md", card)
    e = report["evaluation_subjects_paper_windows"]
    print(f"{out}: sha256 {sha[:16]}..., evaluation per-class accuracy "
          + ", ".join(f"{c} {v:.3f}" for c, v in e["per_class_accuracy"].items())
          + f"; trained in {train_s:.0f} s")


def write_markdown(path, card):
    m = card["metrics"]
    lines = [
        f"# Model card: {card['name']}",
        "",
        card["description"],
        "",
        f"- File: `{card['name']}.onnx`, sha256 `{card['sha256']}` (checked by the controller at start-up).",
        f"- Input `{card['input']['name']}` {card['input']['shape']} ({card['input']['layout']}), features "
        f"`{card['features']}`: {', '.join(card['input']['channels'])}; "
        f"{card['input']['rate_hz']} Hz, {card['input']['units']}; means/stds in `{card['name']}.json`.",
        f"- Output `{card['output']['name']}` {card['output']['shape']}: softmax over {', '.join(card['classes'])}.",
        f"- Data: `{card['data']['command']}`; {card['data']['train_windows']} training windows, "
        f"{card['data']['held_out_windows']} of held-out subjects {', '.join(card['data']['held_out_subjects'])}, "
        f"{card['data']['evaluation_windows']} of the 30 evaluation subjects (never trained on).",
        f"- Training: {card['training']['epochs']} epochs (best {card['training']['best_epoch']}), "
        f"AdamW lr {card['training']['lr']}, batch {card['training']['batch']}, seed {card['training']['seed']}, "
        f"{card['training']['augmentation']}; {card['training']['seconds']} s on this machine, torch {card['training']['torch']}.",
        "- Regenerate: `training/make_models.sh` (data, then this model).",
        "",
        "## Metrics",
        "",
        "| set | windows | accuracy | non-receiving windows with a confident release class |",
        "|---|---|---|---|",
    ]
    for k, v in m.items():
        lines.append(f"| {k.replace('_', ' ')} | {v['windows']} | {v['accuracy']:.4f} | "
                     f"{v['non_receiving_windows_confident_release']} |")
    e = m["evaluation_subjects_paper_windows"]
    lines += ["", "Per-class accuracy, evaluation subjects (the paper's windows, inside each action):", "",
              "| " + " | ".join(card["classes"]) + " |", "|" + "---|" * len(card["classes"]),
              "| " + " | ".join(f"{e['per_class_accuracy'][c]:.3f}" for c in card["classes"]) + " |", "",
              "Confusion matrix (rows: true, columns: predicted), evaluation subjects, the paper's windows:", "",
              "| true \\ predicted | " + " | ".join(card["classes"]) + " |", "|---|" + "---|" * len(card["classes"])]
    for c, row in zip(card["classes"], e["confusion"]["counts"]):
        lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
    lfo = card.get("leave_factor_out") or []
    if lfo:
        lines += ["", "## Leave-factor-out", "",
                  "Trained on one side of a factor, scored on the other (the paper's windows of the evaluation "
                  "subjects; the same architecture and recipe, fewer epochs). Command: `training/make_models.sh`.", "",
                  "| factor | trained on | scored on | accuracy | non-receiving windows with a confident release class |",
                  "|---|---|---|---|---|"]
        for r in lfo:
            e = r["metrics"]["evaluation_subjects_paper_windows"]
            lines.append(f"| {r['factor']} | {r['trained_on']} | {r['scored_on']} | {e['accuracy']:.4f} | "
                         f"{e['non_receiving_windows_confident_release']} |")
    lines += ["", "Trial-level figures (the controller's Tables II and III on the simulator's default and shifted "
              "sessions, with early and unsafe releases): docs/torque.md, \"Figures\"."]
    lines += ["", "Limits: trained on simulated torques only (the simulator's Gen3 statics, its receivers and "
              "sensor models); a real arm's sensor needs a check with its own data (`handover calibrate`, "
              "`handover record`).", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
