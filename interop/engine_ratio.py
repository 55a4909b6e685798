#!/usr/bin/env python3
"""tract vs ONNX Runtime on the same .onnx files and inputs, in the same run.

Runs the Rust half (`cargo bench --bench engines`, tract as the controller
runs it: one core, optimised plan, one kept state), then ONNX Runtime with one
intra- and one inter-op thread on the same files and the same input (x[i] =
(i mod 251) / 251 - 0.5, shape from each model's card), and prints p50/p99
per engine and the ratio tract / ONNX Runtime per model. Two rounds, tract
then ONNX Runtime each time, so drift on a shared machine shows as a spread.

--max-ratio R fails the run when a model's tract / ONNX Runtime passes R
(CI: 3.6, the target 1.2 x the benchmarks' factor 3, on a CPU with AVX-512F:
the vendored tract-core kernels; without them the SSD is at 4.4-4.7).

Usage: engine_ratio.py [--json OUT] [--runs N] [--engines-bin PATH] [--max-ratio R] [MODEL.onnx ...]
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import onnxruntime as ort

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MODELS = ["models/torque_cnn.onnx", "models/fingertip_ssd.onnx"]


def tract(models, runs, engines_bin):
    cmd = [engines_bin] if engines_bin else ["cargo", "bench", "--locked", "--quiet", "--profile", "dev", "--bench", "engines", "--"]
    env = dict(os.environ, ENGINES_RUNS=str(runs))
    out = subprocess.run(cmd + models, cwd=ROOT, env=env, check=True, capture_output=True, text=True).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return {os.path.realpath(r["model"]): r for r in rows}


def onnxruntime(model, runs):
    card = json.load(open(os.path.splitext(model)[0] + ".json"))
    shape = card["input"]["shape"]
    x = ((np.arange(int(np.prod(shape))) % 251) / np.float32(251.0) - np.float32(0.5)).astype(np.float32)
    x = x.reshape(shape)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    s = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    name = s.get_inputs()[0].name
    ts = []
    for i in range(runs + 30):
        t = time.perf_counter()
        s.run(None, {name: x})
        if i >= 30:
            ts.append((time.perf_counter() - t) * 1e3)
    return {"engine": "onnxruntime " + ort.__version__, "p50_ms": float(np.median(ts)),
            "p99_ms": float(np.percentile(ts, 99))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*")
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--engines-bin", help="a built engines bench binary instead of cargo bench")
    ap.add_argument("--max-ratio", type=float, help="fail when a model's tract / ONNX Runtime is above this")
    a = ap.parse_args()
    models = [os.path.realpath(os.path.join(ROOT, m) if not os.path.isabs(m) else m) for m in (a.models or DEFAULT_MODELS)]
    results = {m: {"tract": [], "onnxruntime": []} for m in models}
    for _ in range(a.rounds):
        t = tract(models, a.runs, a.engines_bin)
        for m in models:
            if m not in t:
                sys.exit(f"engine_ratio: tract gave no figure for {m}")
            results[m]["tract"].append(t[m])
            results[m]["onnxruntime"].append(onnxruntime(m, a.runs))
    rows = []
    print(f"{'model':<20} {'tract p50':>10} {'p99':>8} {'ORT p50':>10} {'p99':>8} {'tract/ORT':>10}  (ms, one thread, "
          f"median of {a.rounds} rounds x {a.runs} runs)")
    for m in models:
        med = lambda eng, k: float(np.median([r[k] for r in results[m][eng]]))
        tp50, tp99, op50, op99 = med("tract", "p50_ms"), med("tract", "p99_ms"), med("onnxruntime", "p50_ms"), med("onnxruntime", "p99_ms")
        ratio = tp50 / op50
        spread = [r["p50_ms"] for r in results[m]["tract"]]
        name = os.path.basename(m)
        print(f"{name:<20} {tp50:>10.3f} {tp99:>8.3f} {op50:>10.3f} {op99:>8.3f} {ratio:>10.2f}  "
              f"(tract p50 per round {', '.join(f'{s:.3f}' for s in spread)})")
        rows.append({"model": name, "tract_p50_ms": tp50, "tract_p99_ms": tp99, "onnxruntime_p50_ms": op50,
                     "onnxruntime_p99_ms": op99, "ratio_tract_over_onnxruntime": ratio,
                     "onnxruntime": results[m]["onnxruntime"][0]["engine"], "rounds": a.rounds, "runs": a.runs})
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
            f.write("\n")
    if a.max_ratio is not None:
        over = [f"{r['model']} {r['ratio_tract_over_onnxruntime']:.2f}" for r in rows
                if r["ratio_tract_over_onnxruntime"] > a.max_ratio]
        if over:
            sys.exit(f"engine_ratio: tract / ONNX Runtime past {a.max_ratio}: {', '.join(over)}")
        print(f"engine_ratio: every model within tract / ONNX Runtime <= {a.max_ratio}")


if __name__ == "__main__":
    main()
