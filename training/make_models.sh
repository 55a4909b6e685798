#!/usr/bin/env bash
# Regenerates the training data and the shipped models from seeds:
#   training/make_models.sh            (torque CNN about 2 minutes on an idle 2-core
#                                       machine, the SSD detector about 12 more;
#                                       plus torch's install the first time)
# Data goes to target/data/, models to models/ (with their cards), golden
# fixtures to tests/fixtures/. The venv is target/train-venv (VENV= overrides).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
venv="${VENV:-target/train-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q -r training/requirements.txt
fi
cargo build --release --locked
bin=target/release/handover
t0=$(date +%s)

# ONLY=ssd or ONLY=torque regenerates one model.
only="${ONLY:-all}"
if [ "$only" != ssd ]; then
# Torque CNN: the paper's 10 collection subjects x 6 actions x 30 trials,
# scored on the 30 evaluation subjects (10 trials each, another seed).
collection="$bin sim windows --subjects collection --repeats 30 --seed 1 --out target/data/torque-collection"
evaluation="$bin sim windows --subjects evaluation --repeats 10 --seed 2 --out target/data/torque-evaluation"
$collection
$evaluation
"$venv/bin/python" training/train_torque.py \
    --train target/data/torque-collection --eval target/data/torque-evaluation \
    --out models/torque_cnn.onnx --golden tests/fixtures/torque_cnn_golden.json --epochs 16 --seed 7 \
    --command "${collection#"$bin "} ; ${evaluation#"$bin "}"

echo "make_models: torque CNN done in $(( $(date +%s) - t0 )) s"
fi
t1=$(date +%s)
if [ "$only" != torque ]; then

# SSD fingertip detector: labelled RGB frames (Pascal VOC XML, as labelImg
# writes them) of the 10 collection subjects (2 held out for model selection),
# scored on the 30 evaluation subjects' frames (another seed).
images_collection="$bin sim images --subjects collection --repeats 5 --every 10 --seed 3 --out target/data/images-collection"
images_evaluation="$bin sim images --subjects evaluation --repeats 1 --every 15 --seed 4 --out target/data/images-evaluation"
rm -rf target/data/images-collection target/data/images-evaluation
$images_collection
$images_evaluation
"$venv/bin/python" training/train_ssd.py \
    --train target/data/images-collection --eval target/data/images-evaluation \
    --out models/fingertip_ssd.onnx --golden tests/fixtures/fingertip_ssd_golden.json \
    --val-subjects collection-08,collection-09 --epochs "${SSD_EPOCHS:-20}" --seed 11 --threads 1 \
    --command "${images_collection#"$bin "} ; ${images_evaluation#"$bin "}"
echo "make_models: SSD detector done in $(( $(date +%s) - t1 )) s"
fi

echo "make_models: done in $(( $(date +%s) - t0 )) s"
