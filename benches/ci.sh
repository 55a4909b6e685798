#!/usr/bin/env bash
# The benchmarks in a short mode, checked against benches/budgets.toml
# (run by .ci/run; about two minutes). They use the tests' build: the dev
# profile is optimised (opt-level 3, every crate) with debug assertions on,
# so CI builds the dependencies once, not once per profile. BENCHMARKS.md's
# long figures: BENCH_LONG=1 BENCH_PROFILE=release benches/ci.sh.
#   criterion: core (ring, window, torque CNNs, FSM, SDH encoding) and vision
#     (pre-processing, inference, decoding, depth/grasp, whole path), 1 s each;
#   vision_latency: the whole per-frame path over 500 rendered frames (the
#     landmarks backend's, printed only, over 100);
#   handover bench latency: torque sample -> release bytes on a pty, 10 000
#     cycles at 20x, then 400 at the real 40 Hz (the cycle's jitter);
#   kortex_poll: the Kortex base emulator polled at 1 kHz, 10 s (60 long),
#     half of it a bare 1 kHz loop: the machine's timer floor;
#   budgets: the summary table; fails only past budget x factor.
# A stage past its limit gets another run of the whole suite (at most three
# in all), and each stage is judged on its best run: a regression of our
# code is past the line in every run, a slow spell of this shared VM (stop
# 26's CI: the torque CNN at 168 us beside 89 us for the same network,
# releases 22 % late; a quiet fresh-clone run on 2026-12-20: 141 us against
# 75-90 us that morning) seldom lasts three. Every run's figures are printed.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/bench-ci
if [ "${BENCH_LONG:-0}" = 1 ]; then
    short=(--warm-up-time 2 --measurement-time 5)
    frames=5000 landmark_frames=5000 cycles=50000 rt_cycles=4000 kortex_s=60
else
    short=(--warm-up-time 0.3 --measurement-time 1 --sample-size 20)
    # The landmarks path is printed, not budgeted: 100 of its ~40 ms frames.
    frames=500 landmark_frames=100 cycles=10000 rt_cycles=400 kortex_s=10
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
    VISION_LATENCY_FRAMES=$frames VISION_LATENCY_LANDMARK_FRAMES=$landmark_frames cargo bench --locked --quiet "${profile[@]}" --bench vision_latency > "$dir/vision_latency.txt"
    cat "$dir/vision_latency.txt"
    # The SSD path has the budget; the landmarks path (when its model is there) is printed.
    grep '^{"backend":"ssd"' "$dir/vision_latency.txt" > "$dir/vision_latency.json"
    cargo run --locked --quiet "${profile[@]}" -- bench latency --cycles "$cycles" --realtime-cycles "$rt_cycles" \
        --json "$dir/latency.json"
    KORTEX_POLL_SECONDS=$kortex_s cargo bench --locked --quiet "${profile[@]}" --bench kortex_poll > "$dir/kortex_poll.json"
    cat "$dir/kortex_poll.json"
    unset CRITERION_HOME
}

# Up to three runs: each stage is judged on its best run so far.
runs=()
for n in 1 2 3; do
    [ "$n" = 1 ] || echo "benchmarks: a stage is past its limit; run $n of the whole suite, each stage judged on its best run"
    suite "$out/run-$n"
    runs+=("$out/run-$n")
    if cargo bench --locked --quiet "${profile[@]}" --bench budgets -- "${runs[@]}"; then
        exit 0
    fi
done
exit 1
