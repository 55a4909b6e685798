#!/usr/bin/env bash
# The benchmarks in a short mode, checked against benches/budgets.toml
# (run by .ci/run; about two minutes). They use the tests' build: the dev
# profile is optimised (opt-level 3, every crate) with debug assertions on,
# so CI builds the dependencies once, not once per profile. BENCHMARKS.md's
# long figures: BENCH_LONG=1 BENCH_PROFILE=release benches/ci.sh.
#   criterion: core (ring, window, torque CNNs, FSM, SDH encoding) and vision
#     (pre-processing, inference, decoding, depth/grasp, whole path), 1 s each;
#   vision_latency: the whole per-frame path over 500 rendered frames;
#   handover bench latency: torque sample -> release bytes on a pty, 10 000
#     cycles at 20x, then 400 at the real 40 Hz (the cycle's jitter);
#   kortex_poll: the Kortex base emulator polled at 1 kHz, 10 s (60 long),
#     half of it a bare 1 kHz loop: the machine's timer floor;
#   budgets: the summary table; fails only past budget x factor.
# A stage past its limit gets one more run of the whole suite, and each stage
# is judged on the better of its two runs: a regression of our code is past
# the line in both, a slow spell of this shared VM (stop 26's CI: the torque
# CNN at 168 us beside 89 us for the same network, releases 22 % late) seldom
# lasts two runs. Both runs' figures are printed.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/bench-ci
if [ "${BENCH_LONG:-0}" = 1 ]; then
    short=(--warm-up-time 2 --measurement-time 5)
    frames=5000 cycles=50000 rt_cycles=4000 kortex_s=60
else
    short=(--warm-up-time 0.3 --measurement-time 1 --sample-size 20)
    frames=500 cycles=10000 rt_cycles=400 kortex_s=10
fi
export RUST_LOG=warn
profile=(--profile "${BENCH_PROFILE:-dev}")

# One run of every benchmark into $1 (criterion's estimates under $1/criterion).
suite() {
    local dir="$1"
    rm -rf "$dir"
    mkdir -p "$dir"
    export CRITERION_HOME="$dir/criterion"
    cargo bench --locked --quiet "${profile[@]}" --bench core -- "${short[@]}" 2>&1 | grep -E "^[a-z_0-9]+ |time:" || true
    cargo bench --locked --quiet "${profile[@]}" --bench vision -- "${short[@]}" 2>&1 | grep -E "^[a-z_0-9]+ |time:|skipped" || true
    VISION_LATENCY_FRAMES=$frames cargo bench --locked --quiet "${profile[@]}" --bench vision_latency > "$dir/vision_latency.txt"
    cat "$dir/vision_latency.txt"
    # The SSD path has the budget; the landmarks path (when its model is there) is printed.
    grep '^{"backend":"ssd"' "$dir/vision_latency.txt" > "$dir/vision_latency.json"
    cargo run --locked --quiet "${profile[@]}" -- bench latency --cycles "$cycles" --realtime-cycles "$rt_cycles" \
        --json "$dir/latency.json"
    KORTEX_POLL_SECONDS=$kortex_s cargo bench --locked --quiet "${profile[@]}" --bench kortex_poll > "$dir/kortex_poll.json"
    cat "$dir/kortex_poll.json"
    unset CRITERION_HOME
}

suite "$out/run-1"
if cargo bench --locked --quiet "${profile[@]}" --bench budgets -- "$out/run-1"; then
    exit 0
fi
echo "benchmarks: a stage is past its limit; the whole suite once more, each stage judged on its better run"
suite "$out/run-2"
cargo bench --locked --quiet "${profile[@]}" --bench budgets -- "$out/run-1" "$out/run-2"
