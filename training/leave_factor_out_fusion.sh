#!/usr/bin/env bash
# Fusion and torque-only under leave-factor-out (issue 31): for each factor
# of the training world, a torque CNN trained as the shipped one is
# (collection subjects, 60 repeats, 12 epochs, seed 7) but on one side of the
# factor only, then evaluated with the release rule on a 360-trial session
# of the other side (evaluation subjects, seed 2), the grasp verdicts from
# the simulator's ground truth so that the torque branch alone is measured.
# The shipped model is scored on the same sessions, for the row beside it.
#   training/leave_factor_out_fusion.sh      (about 6 minutes on 2 cores)
# Needs the training venv (training/make_models.sh makes it) and a built
# binary (HANDOVER_BIN, default target/debug/handover). Everything goes to
# target/lfo-fusion/; the table is printed at the end.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
venv="${VENV:-target/train-venv}"
bin="${HANDOVER_BIN:-target/debug/handover}"
out=target/lfo-fusion
mkdir -p "$out"
[ -x "$venv/bin/python" ] || { echo "no training venv at $venv: run training/make_models.sh once"; exit 1; }
[ -x "$bin" ] || { echo "no binary at $bin: cargo build --locked"; exit 1; }

# A configuration with ground-truth grasp verdicts and a given torque model.
# Written at the repository root: the configuration's model paths are
# relative to its own folder.
config_for() {
    local model="$1" cfg="$2"
    sed -e 's/^verdicts = "detector"$/verdicts = "ground-truth"/' \
        -e "s|^model = \"models/torque_cnn.onnx\"$|model = \"$model\"|" config.toml > "$cfg"
    grep -q '^verdicts = "ground-truth"$' "$cfg" && grep -q "^model = \"$model\"$" "$cfg" \
        || { echo "could not derive $cfg from config.toml"; exit 1; }
}
shipped_cfg="$out/config-shipped.toml"
config_for "$root/models/torque_cnn.onnx" "$shipped_cfg"

row() {
    python3 - "$@" <<'EOF'
import json, sys
label, summary = sys.argv[1], sys.argv[2]
s = json.load(open(summary))
t3 = s["table_iii"]
cells = [f'{100 * t3[m]["rate"]:.1f} % ({t3[m]["unsafe_releases"]} unsafe)' for m in ("fusion", "torque-only")]
weak = [b for b in s["table_iv"] if b["group"] == "holds, peak force" and b["bin"] in ("0-2 N", "2-5 N")]
n = sum(b["trials"] for b in weak)
k = sum(b["successes"]["fusion"] for b in weak)
onset = t3["fusion"].get("after_force_onset_ms")
onset = f'{onset["median"]:.0f} / {onset["p90"]:.0f}' if onset else "-"
print(f"| {label} | {cells[0]} | {cells[1]} | {k}/{n} | {onset} |")
EOF
}

table=()
for pair in poses:poses-left:poses-right mass:light:heavy sensor:clean-sensor:rough-sensor; do
    IFS=: read -r factor trained scored <<< "$pair"
    "$bin" sim windows --subjects collection --repeats 60 --seed 1 --world training --only "$trained" \
        --out "$out/windows-$trained"
    "$bin" sim windows --subjects evaluation --repeats 3 --seed 2 --world training --only "$scored" \
        --out "$out/windows-$scored"
    "$bin" sim session --subjects evaluation --repeats 2 --seed 2 --world training --only "$scored" \
        --out "$out/session-$scored.mcap"
    "$venv/bin/python" training/train_torque.py --train "$out/windows-$trained" --eval "$out/windows-$scored" \
        --out "$out/cnn-$trained.onnx" --golden "$out/golden-$trained.json" --epochs 12 --seed 7 \
        --command "sim windows --subjects collection --repeats 60 --seed 1 --world training --only $trained" \
        | tail -n 1
    cfg="$out/config-$trained.toml"
    config_for "$root/$out/cnn-$trained.onnx" "$cfg"
    RUST_LOG=error "$bin" eval "$out/session-$scored.mcap" --modes fusion,torque --config "$cfg" \
        --out "$out/eval-$trained" > /dev/null
    RUST_LOG=error "$bin" eval "$out/session-$scored.mcap" --modes fusion,torque --config "$shipped_cfg" \
        --out "$out/eval-shipped-$scored" > /dev/null
    table+=("$(row "$factor: shipped model (saw both sides), $scored session" "$out/eval-shipped-$scored/summary.json")")
    table+=("$(row "$factor: trained on $trained only, $scored session" "$out/eval-$trained/summary.json")")
done
echo "| model, session | fusion | torque-only | holds < 5 N released (fusion) | onset p50 / p90 ms (fusion) |"
echo "|---|---|---|---|---|"
printf '%s\n' "${table[@]}"
