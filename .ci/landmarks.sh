#!/usr/bin/env bash
# The hand-landmark model (training/landmarks/setup.sh: MediaPipe's weights
# from the pinned PyPI wheel, converted and checked) and real photographs no
# one here made, from Debian's opencv-doc (fetched with apt): handSrc.jpg (a
# hand) and photographs that show no hand (fruits, a baboon, buildings, ...).
# All cached under target/landmarks-cache, for the landmarks tests and the
# labeller's interop check.
set -euo pipefail
cd "$(dirname "$0")/.."
cache="target/landmarks-cache"
# name, path inside the package, sha256
photos=(
  "handSrc.jpg html/handSrc.jpg 088532ab39ada21d9e332fa576d01d516bf4b8999c54a2c75665b35989f197fd"
  "no-hand/fruits.jpg data/fruits.jpg 9c031d80a1c52da5eca790db896baffec6a7e52bf786cdb7bbfca5c7f880e6a1"
  "no-hand/baboon.jpg data/baboon.jpg 1a1dd18d78eec44420af3b0b7f08ee3d41c982916cae3ce203d7ff35d754cc0f"
  "no-hand/building.jpg data/building.jpg 742a1baad62ac82e91e718e77eedf7e85c2eddc4badfb8c87c6cbc86c45a8b07"
  "no-hand/apple.jpg data/apple.jpg e86879de3d9a807dedc742a8f464f39e6b74bbb531a1fba3583155d94997d1cd"
  "no-hand/orange.jpg data/orange.jpg 152c20d2f380ac985de25e474e1a5f06ed34b932191342099b8272a63a15a079"
  "no-hand/home.jpg data/home.jpg 23b8cf46a1965d0ec33459b875aed43187802834db49e0daa9fa2cc842e9d8d2"
  "no-hand/board.jpg data/board.jpg 4c9a24ba67138ad5486d550f586cc5dd1161be112f1c1bea336d6c550cdf255f"
  "no-hand/starry_night.jpg data/starry_night.jpg accda7a19a90f22a4a922fdc8c230167d7abf5f80882171e2cee125c5f12481d"
)
mkdir -p "$cache/no-hand"
all_cached() {
  local entry name sha
  for entry in "${photos[@]}"; do
    read -r name _ sha <<< "$entry"
    echo "$sha  $cache/$name" | sha256sum -c --status 2> /dev/null || return 1
  done
}
if ! all_cached; then
  # apt-get download writes into the current folder (95 MB, kept only until
  # the photographs are out of it).
  (cd "$cache" && { apt-get download opencv-doc 2> /dev/null || { apt-get update -qq && apt-get download opencv-doc; }; })
  for entry in "${photos[@]}"; do
    read -r name inside sha <<< "$entry"
    case "$inside" in
      html/*) inside="./usr/share/doc/opencv-doc/opencv4/$inside" ;;
      data/*) inside="./usr/share/doc/opencv-doc/examples/$inside" ;;
    esac
    dpkg-deb --fsys-tarfile "$cache"/opencv-doc_*.deb | tar -xO "$inside" > "$cache/$name"
    echo "$sha  $cache/$name" | sha256sum -c --status \
      || { echo "landmarks: $cache/$name is not the photograph the tests expect"; exit 1; }
  done
  rm -f "$cache"/opencv-doc_*.deb
fi
training/landmarks/setup.sh --photo "$cache/handSrc.jpg"
