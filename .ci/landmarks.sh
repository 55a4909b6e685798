#!/usr/bin/env bash
# The hand-landmark model (training/landmarks/setup.sh: MediaPipe's weights
# from the pinned PyPI wheel, converted and checked) and a real photograph
# of a hand no one here made (handSrc.jpg from Debian's opencv-doc, fetched
# with apt), both cached under target/landmarks-cache, for the landmarks
# tests and the labeller's interop check.
set -euo pipefail
cd "$(dirname "$0")/.."
cache="target/landmarks-cache"
photo="$cache/handSrc.jpg"
photo_sha="088532ab39ada21d9e332fa576d01d516bf4b8999c54a2c75665b35989f197fd"
mkdir -p "$cache"
if ! echo "$photo_sha  $photo" | sha256sum -c --status 2> /dev/null; then
  # apt-get download writes into the current folder (95 MB, kept only until
  # the photo is out of it).
  (cd "$cache" && { apt-get download opencv-doc 2> /dev/null || { apt-get update -qq && apt-get download opencv-doc; }; })
  dpkg-deb --fsys-tarfile "$cache"/opencv-doc_*.deb \
    | tar -xO ./usr/share/doc/opencv-doc/opencv4/html/handSrc.jpg > "$photo"
  rm -f "$cache"/opencv-doc_*.deb
  echo "$photo_sha  $photo" | sha256sum -c --status \
    || { echo "landmarks: $photo is not the photograph the tests expect"; exit 1; }
fi
training/landmarks/setup.sh --photo "$photo"
