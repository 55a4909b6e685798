#!/usr/bin/env bash
# Checks the control box's package (CI runs it after deploy/build-deb.sh):
#   deploy/check-deb.sh target/debian/handover_*.deb
# 1. its file list holds what a control box needs, and the configuration is
#    a conffile;
# 2. unpacked, the unit verifies (systemd-analyze verify, ExecStart pointed at
#    the unpacked binary, man pages from the package) and the packaged
#    binary accepts the packaged configuration with the packaged models;
# 3. installed with dpkg on this machine (root, no handover installed yet),
#    `handover check-config /etc/handover/config.toml` passes as the unit's
#    ExecStartPre runs it, the unit verifies in place, and the package is
#    purged again.
set -euo pipefail
deb="${1:?usage: deploy/check-deb.sh PACKAGE.deb}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "-- the file list"
dpkg-deb --contents "$deb" | awk '{print $6}' | sed 's|^\./|/|' > "$work/files"
for f in /usr/bin/handover /etc/handover/config.toml \
    /usr/lib/systemd/system/handover.service /usr/lib/udev/rules.d/60-handover-cpu-latency.rules \
    /usr/share/handover/models/torque_cnn.onnx /usr/share/handover/models/torque_cnn.json \
    /usr/share/handover/models/torque_cnn.md \
    /usr/share/handover/models/fingertip_ssd.onnx /usr/share/handover/models/fingertip_ssd.json \
    /usr/share/handover/models/fingertip_ssd.md \
    /usr/share/man/man1/handover.1.gz /usr/share/man/man1/handover-run.1.gz \
    /usr/share/bash-completion/completions/handover /usr/share/zsh/vendor-completions/_handover \
    /usr/share/fish/vendor_completions.d/handover.fish \
    /usr/share/doc/handover/README.md /usr/share/doc/handover/copyright; do
    grep -qxF "$f" "$work/files" || { echo "check-deb: $deb lacks $f"; exit 1; }
done
dpkg-deb --ctrl-tarfile "$deb" | tar -xO ./conffiles > "$work/conffiles"
grep -qxF /etc/handover/config.toml "$work/conffiles" \
    || { echo "check-deb: /etc/handover/config.toml is not a conffile"; exit 1; }
echo "$(wc -l < "$work/files") paths, /etc/handover/config.toml a conffile"

echo "-- the unpacked tree"
tree="$work/root"
dpkg-deb -x "$deb" "$tree"
sed "s|/usr/bin/handover|$tree/usr/bin/handover|g" "$tree/usr/lib/systemd/system/handover.service" \
    > "$work/handover.service"
MANPATH="$tree/usr/share/man" systemd-analyze verify "$work/handover.service"
sed "s|\"/usr/share/handover/|\"$tree/usr/share/handover/|" "$tree/etc/handover/config.toml" > "$work/config.toml"
"$tree/usr/bin/handover" check-config "$work/config.toml" > /dev/null
"$tree/usr/bin/handover" --version

echo "-- installed with dpkg"
if [ "$(id -u)" != 0 ] || dpkg-query -W handover > /dev/null 2>&1; then
    why="not root, or a handover package is already installed here"
    [ -z "${HANDOVER_CI:-}" ] || { echo "check-deb: HANDOVER_CI is set and cannot install: $why"; exit 1; }
    echo "skipped: $why"
    exit 0
fi
trap 'dpkg --purge handover > /dev/null 2>&1 || true; rm -rf "$work"' EXIT
dpkg -i "$deb"
/usr/bin/handover check-config /etc/handover/config.toml > /dev/null
getent passwd handover > /dev/null || { echo "check-deb: postinst made no handover user"; exit 1; }
systemd-analyze verify /usr/lib/systemd/system/handover.service
dpkg --purge handover
[ ! -e /usr/bin/handover ] || { echo "check-deb: /usr/bin/handover left after purge"; exit 1; }
echo "installed, checked its configuration, verified its unit and purged"
