#!/usr/bin/env bash
# Regenerates the training data and the shipped models from seeds:
#   training/make_models.sh            (torque CNN with its leave-factor-out runs
#                                       about 4 minutes on a 2-core machine, the SSD
#                                       detector about 75 more;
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
# HANDOVER_BIN=target/debug/handover uses a binary already built (the dev
# profile is optimised too; the data are the same).
if [ -n "${HANDOVER_BIN:-}" ]; then
    bin="$HANDOVER_BIN"
else
    cargo build --release --locked
    bin=target/release/handover
fi
t0=$(date +%s)

# ONLY=ssd or ONLY=torque regenerates one model.
only="${ONLY:-all}"
if [ "$only" != ssd ]; then
# Torque CNN on the features (src/torque/features.rs): 10 collection
# subjects x 6 actions x 60 trials (twice the paper's 30: the training world's
# spread needs it; issue 18's table) across the training world (a pose,
# object and sensor model per block of six trials), scored on the 30
# evaluation subjects (10 trials each, another seed) and on the shifted world
# (every factor outside the training ranges).
collection="$bin sim windows --subjects collection --repeats 60 --seed 1 --world training --out target/data/torque-collection"
evaluation="$bin sim windows --subjects evaluation --repeats 10 --seed 2 --world training --out target/data/torque-evaluation"
shifted="$bin sim windows --subjects evaluation --repeats 1 --seed 5 --world shifted --out target/data/torque-shifted"
$collection
$evaluation
$shifted
# Leave-factor-out: trained on one side of a factor, scored on the other.
mkdir -p target/lfo
lfo=()
for pair in poses:poses-left:poses-right mass:light:heavy sensor:clean-sensor:rough-sensor; do
    IFS=: read -r factor trained scored <<< "$pair"
    train_cmd="$bin sim windows --subjects collection --repeats 10 --seed 1 --world training --only $trained --out target/data/lfo-$trained"
    eval_cmd="$bin sim windows --subjects evaluation --repeats 3 --seed 2 --world training --only $scored --out target/data/lfo-$scored-eval"
    $train_cmd
    $eval_cmd
    "$venv/bin/python" training/train_torque.py --no-export --describe "$factor:$trained:$scored" \
        --train "target/data/lfo-$trained" --eval "target/data/lfo-$scored-eval" \
        --out target/lfo/unused.onnx --golden target/lfo/unused.json --epochs 8 --seed 7 \
        --command "${train_cmd#"$bin "} ; ${eval_cmd#"$bin "}" | tail -n 1 > "target/lfo/$factor.json"
    lfo+=(--leave-factor-out "target/lfo/$factor.json")
done
"$venv/bin/python" training/train_torque.py \
    --train target/data/torque-collection --eval target/data/torque-evaluation \
    --extra-eval shifted_world=target/data/torque-shifted "${lfo[@]}" \
    --out models/torque_cnn.onnx --golden tests/fixtures/torque_cnn_golden.json --epochs 12 --seed 7 \
    --command "${collection#"$bin "} ; ${evaluation#"$bin "} ; ${shifted#"$bin "}"

echo "make_models: torque CNN done in $(( $(date +%s) - t0 )) s"
fi
t1=$(date +%s)
if [ "$only" != torque ]; then

# SSD fingertip detector: labelled RGB frames (Pascal VOC XML, as labelImg
# writes them) of the 10 collection subjects (2 held out for model selection)
# in both hand looks (the skinned WebXR mesh and the capsule hands: issue 20),
# scored on the 30 evaluation subjects' frames (another seed), mesh hands first,
# the capsule look as a further set.
images_collection="$bin sim images --subjects collection --repeats 5 --every 10 --seed 3 --out target/data/images-collection"
images_collection_mesh="$bin sim images --subjects collection --repeats 7 --every 10 --seed 3 --hands mesh --out target/data/images-collection-mesh"
images_evaluation="$bin sim images --subjects evaluation --repeats 1 --every 15 --seed 4 --out target/data/images-evaluation"
images_evaluation_mesh="$bin sim images --subjects evaluation --repeats 1 --every 15 --seed 4 --hands mesh --out target/data/images-evaluation-mesh"
rm -rf target/data/images-collection target/data/images-collection-mesh \
    target/data/images-evaluation target/data/images-evaluation-mesh
$images_collection
$images_collection_mesh
$images_evaluation
$images_evaluation_mesh
"$venv/bin/python" training/train_ssd.py \
    --train target/data/images-collection-mesh,target/data/images-collection \
    --eval target/data/images-evaluation-mesh --extra-eval capsules=target/data/images-evaluation \
    --out models/fingertip_ssd.onnx --golden tests/fixtures/fingertip_ssd_golden.json \
    --val-subjects collection-08,collection-09 --epochs "${SSD_EPOCHS:-18}" --seed 11 --threads "${SSD_THREADS:-2}" \
    --command "${images_collection#"$bin "} ; ${images_collection_mesh#"$bin "} ; ${images_evaluation#"$bin "} ; ${images_evaluation_mesh#"$bin "}"
echo "make_models: SSD detector done in $(( $(date +%s) - t1 )) s"
fi

echo "make_models: done in $(( $(date +%s) - t0 )) s"
