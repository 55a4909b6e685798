#!/usr/bin/env bash
# Fuzzes one target with libFuzzer for SECONDS (default 600), without
# cargo-fuzz: the same instrumentation flags cargo-fuzz passes
# (SanitizerCoverage, no ASan: the crate's code is safe Rust), on the
# nightly toolchain. Targets (fuzz_targets/):
#   cdr_decode     the CDR reader, every ROS 2 message type (seeds/: one
#                  hand-encoded message of each type)
#   kortex_decode  the Kortex API's frames, payloads and TCP stream
#                  (seeds/kortex/, made by its make_seeds.py)
# The corpus grows in corpus/TARGET (not committed).
#
#   fuzz/run.sh [SECONDS] [TARGET]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
seconds="${1:-600}"
name="${2:-cdr_decode}"
cd "$here"
case "$name" in
  cdr_decode) seeds=seeds ;;
  kortex_decode) seeds=seeds/kortex ;;
  *) echo "fuzz/run.sh: unknown target $name (cdr_decode, kortex_decode)"; exit 2 ;;
esac
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
target=x86_64-unknown-linux-gnu
cargo +nightly build --release --locked --target "$target" --bin "$name"
mkdir -p "corpus/$name"
find "$seeds" -maxdepth 1 -type f ! -name '*.py' -exec cp -n {} "corpus/$name/" \;
"target/$target/release/$name" -max_total_time="$seconds" -rss_limit_mb=2048 -max_len=4096 \
  -print_final_stats=1 "corpus/$name"
