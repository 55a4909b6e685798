#!/usr/bin/env bash
# The control box's package, target/debian/handover_VERSION-1_ARCH.deb:
#   deploy/build-deb.sh              builds the release profile, then packages it
#   deploy/build-deb.sh --binary B   packages the binary B as it is (CI: the
#                                    optimised dev binary its tests ran)
# Needs cargo-deb (`cargo install --locked cargo-deb`). The package's metadata
# and file list are Cargo.toml's [package.metadata.deb]; this script makes
# the assets that are generated: the configuration with the installed model
# paths, the man pages and the completions (target/deb-assets/), all from
# the binary that is packaged.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
binary=""
if [ "${1:-}" = --binary ]; then
    binary="${2:?--binary needs a path}"
fi
command -v cargo-deb > /dev/null || { echo "build-deb: cargo-deb is not installed (cargo install --locked cargo-deb)"; exit 1; }

# cargo deb packages target/release/handover, whatever the target folder:
# a given binary goes into a target folder of its own so that a developer's
# target/release is left alone.
if [ -n "$binary" ]; then
    export CARGO_TARGET_DIR="$root/target/deb-ci"
    mkdir -p "$CARGO_TARGET_DIR/release"
    cp "$binary" "$CARGO_TARGET_DIR/release/handover"
else
    cargo build --release --locked
fi
bin="${CARGO_TARGET_DIR:-$root/target}/release/handover"

assets="$root/target/deb-assets"
rm -rf "$assets"
mkdir -p "$assets/man" "$assets/completions"
# Installed, the configuration lives in /etc/handover and the models in
# /usr/share/handover/models: the default's relative model paths made absolute.
sed -E 's%^(model|detector_model) = "models/%\1 = "/usr/share/handover/models/%' config.toml > "$assets/config.toml"
if grep -n '"models/' "$assets/config.toml"; then
    echo "build-deb: a model path above is still relative to the source tree"
    exit 1
fi
"$bin" man --out "$assets/man" > /dev/null
"$bin" completions bash > "$assets/completions/handover.bash"
"$bin" completions zsh > "$assets/completions/_handover"
"$bin" completions fish > "$assets/completions/handover.fish"

cargo deb --no-build --locked --output "$root/target/debian/"
