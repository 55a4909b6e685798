#!/usr/bin/env bash
# Fuzzes the CDR reader (fuzz_targets/cdr_decode.rs) with libFuzzer for
# SECONDS (default 600), without cargo-fuzz: the same instrumentation
# flags cargo-fuzz passes (SanitizerCoverage, no ASan: the crate's code is
# safe Rust), on the nightly toolchain. Seeds: one hand-encoded message of
# each ROS 2 type (seeds/), the corpus grows in corpus/ (not committed).
#
#   fuzz/run.sh [SECONDS]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
seconds="${1:-600}"
cd "$here"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
target=x86_64-unknown-linux-gnu
cargo +nightly build --release --locked --target "$target" --bin cdr_decode
mkdir -p corpus/cdr_decode
cp -n seeds/* corpus/cdr_decode/ 2>/dev/null || true
"target/$target/release/cdr_decode" -max_total_time="$seconds" -rss_limit_mb=2048 -max_len=4096 \
  -print_final_stats=1 corpus/cdr_decode
