#!/usr/bin/env bash
# Regenerates the training data and the shipped models from seeds:
#   training/make_models.sh            (torque CNN with its leave-factor-out runs
#                                       about 4 minutes on a 2-core machine; the SSD
#                                       detector about 75 more on the ray caster's
#                                       frames, then about 75 more fine-tuned on both
#                                       renderers, 60 of them Cycles; plus torch's and
#                                       bpy's installs the first time)
#   RAYCASTER_ONLY=1 training/make_models.sh   (no Blender: the ray caster's model
#                                       alone, into target/models/raycaster-only/;
#                                       models/ keeps its SSD)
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
# The ray caster's model: never a Blender frame (the leave-renderer-out
# rows of docs/simulator.md's vision table are this model's), and the start of the
# shipped one below.
raycaster=target/models/raycaster-only
mkdir -p "$raycaster"
"$venv/bin/python" training/train_ssd.py \
    --train target/data/images-collection-mesh,target/data/images-collection \
    --eval target/data/images-evaluation-mesh --extra-eval capsules=target/data/images-evaluation \
    --out "$raycaster/fingertip_ssd.onnx" --golden "$raycaster/fingertip_ssd_golden.json" \
    --val-subjects collection-08,collection-09 --epochs "${SSD_EPOCHS:-18}" --seed 11 --threads "${SSD_THREADS:-2}" \
    --command "${images_collection#"$bin "} ; ${images_collection_mesh#"$bin "} ; ${images_evaluation#"$bin "} ; ${images_evaluation_mesh#"$bin "}"
echo "make_models: SSD detector (ray caster) done in $(( $(date +%s) - t1 )) s"
fi

# The shipped SSD (issue 30): the ray caster's model fine-tuned on both
# renderers. Blender's Cycles (training/blender, bpy) draws collection frames
# from their scene description, plainly and with its domain randomisation;
# the ray caster adds frames with its own (--looks randomised: warm,
# stone-like walls and skin-toned clutter, without which a fine-tune finds
# fingertips on sunlit stone in a photograph); and about a quarter of the
# frames hold the same hands and looks but no object, in both renderers
# (--without-object: without them the fine-tune reports an object in a blank
# frame). Scored on both renderers: the ray caster's evaluation subjects,
# plain and randomised, object-free evaluation frames of each renderer, and
# the evaluation session that Cycles re-rendered (BLENDER_SESSION names its
# folder, drawn first by docs/simulator.md's commands).
if [ "${RAYCASTER_ONLY:-0}" != 1 ] && [ "$only" != torque ]; then
t2=$(date +%s)
bvenv=target/bpy
[ -x "$bvenv/bin/python" ] || { python3 -m venv "$bvenv" && "$bvenv/bin/pip" install -q -r training/blender/requirements.txt; }
ft_mesh="$bin sim images --subjects collection --repeats 2 --every 10 --seed 3 --hands mesh --out target/data/ft-collection-mesh"
ft_capsules="$bin sim images --subjects collection --repeats 1 --every 10 --seed 3 --out target/data/ft-collection"
scene_plain="$bin sim images --subjects collection --repeats 1 --every 20 --seed 21 --hands mesh --scene --out target/data/blender-train-21"
scene_dr="$bin sim images --subjects collection --repeats 1 --every 20 --seed 22 --hands mesh --scene --out target/data/blender-train-22"
neg_mesh="$bin sim images --subjects collection --repeats 1 --every 20 --seed 31 --hands mesh --without-object --out target/data/neg-mesh"
neg_capsules="$bin sim images --subjects collection --repeats 1 --every 20 --seed 32 --without-object --out target/data/neg-capsules"
neg_scene_plain="$bin sim images --subjects collection --repeats 1 --every 40 --seed 33 --hands mesh --without-object --scene --out target/data/neg-blender-33"
neg_scene_dr="$bin sim images --subjects collection --repeats 1 --every 40 --seed 34 --hands mesh --without-object --scene --out target/data/neg-blender-34"
neg_eval="$bin sim images --subjects evaluation --repeats 1 --every 30 --seed 4 --hands mesh --without-object --out target/data/neg-evaluation-mesh"
neg_eval_scene="$bin sim images --subjects evaluation --repeats 1 --every 60 --seed 36 --hands mesh --without-object --scene --out target/data/neg-blender-eval-36"
dr_mesh="$bin sim images --subjects collection --repeats 1 --every 10 --seed 51 --hands mesh --looks randomised --out target/data/dr-mesh"
dr_capsules="$bin sim images --subjects collection --repeats 1 --every 20 --seed 52 --looks randomised --out target/data/dr-capsules"
dr_neg_mesh="$bin sim images --subjects collection --repeats 1 --every 20 --seed 53 --hands mesh --looks randomised --without-object --out target/data/dr-neg-mesh"
dr_neg_eval="$bin sim images --subjects evaluation --repeats 1 --every 30 --seed 54 --hands mesh --looks randomised --without-object --out target/data/dr-neg-evaluation-mesh"
dr_eval="$bin sim images --subjects evaluation --repeats 1 --every 30 --seed 55 --hands mesh --looks randomised --out target/data/dr-evaluation-mesh"
rm -rf target/data/ft-collection-mesh target/data/ft-collection target/data/blender-train-21 target/data/blender-train-22 \
    target/data/neg-mesh target/data/neg-capsules target/data/neg-blender-33 target/data/neg-blender-34 \
    target/data/neg-evaluation-mesh target/data/neg-blender-eval-36 target/data/dr-mesh target/data/dr-capsules \
    target/data/dr-neg-mesh target/data/dr-neg-evaluation-mesh target/data/dr-evaluation-mesh
for c in "$ft_mesh" "$ft_capsules" "$scene_plain" "$scene_dr" "$neg_mesh" "$neg_capsules" "$neg_scene_plain" \
    "$neg_scene_dr" "$neg_eval" "$neg_eval_scene" "$dr_mesh" "$dr_capsules" "$dr_neg_mesh" "$dr_neg_eval" "$dr_eval"; do
    $c
done
cycles_plain="training/blender/render_scene.py target/data/blender-train-21/scene.jsonl --out target/data/cycles-train-21 --samples 16 --jobs 2"
cycles_dr="training/blender/render_scene.py target/data/blender-train-22/scene.jsonl --out target/data/cycles-train-22-dr --samples 16 --jobs 2 --randomise 23"
neg_cycles_plain="training/blender/render_scene.py target/data/neg-blender-33/scene.jsonl --out target/data/neg-cycles-33 --samples 16 --jobs 2"
neg_cycles_dr="training/blender/render_scene.py target/data/neg-blender-34/scene.jsonl --out target/data/neg-cycles-34-dr --samples 16 --jobs 2 --randomise 35"
neg_cycles_eval="training/blender/render_scene.py target/data/neg-blender-eval-36/scene.jsonl --out target/data/neg-cycles-eval-36 --samples 16 --jobs 2"
rm -rf target/data/cycles-train-21 target/data/cycles-train-22-dr target/data/neg-cycles-33 target/data/neg-cycles-34-dr \
    target/data/neg-cycles-eval-36
for c in "$cycles_plain" "$cycles_dr" "$neg_cycles_plain" "$neg_cycles_dr" "$neg_cycles_eval"; do
    "$bvenv/bin/python" $c
done
session="${BLENDER_SESSION:-target/blender-session/cycles}"
session_eval=()
if [ -d "$session" ]; then
    session_eval=(--extra-eval cycles_session="$session")
else
    echo "make_models: no Cycles session in $session: the card scores none (docs/simulator.md, \"A session re-rendered by Cycles\", draws one)"
fi
"$venv/bin/python" training/train_ssd.py --init "$raycaster/fingertip_ssd.onnx" \
    --train target/data/ft-collection-mesh,target/data/ft-collection,target/data/cycles-train-21,target/data/cycles-train-22-dr,target/data/neg-mesh,target/data/neg-capsules,target/data/neg-cycles-33,target/data/neg-cycles-34-dr,target/data/dr-mesh,target/data/dr-capsules,target/data/dr-neg-mesh \
    --eval target/data/images-evaluation-mesh --extra-eval capsules=target/data/images-evaluation \
    --extra-eval object_free=target/data/neg-evaluation-mesh --extra-eval object_free_cycles=target/data/neg-cycles-eval-36 \
    --extra-eval randomised=target/data/dr-evaluation-mesh --extra-eval object_free_randomised=target/data/dr-neg-evaluation-mesh \
    "${session_eval[@]}" \
    --out models/fingertip_ssd.onnx --golden tests/fixtures/fingertip_ssd_golden.json \
    --val-subjects collection-08,collection-09 --epochs "${SSD_FT_EPOCHS:-5}" --lr 1e-3 --val-every 1 --seed 11 --threads "${SSD_THREADS:-2}" \
    --command "${ft_mesh#"$bin "} ; ${ft_capsules#"$bin "} ; ${scene_plain#"$bin "} ; ${scene_dr#"$bin "} ; ${neg_mesh#"$bin "} ; ${neg_capsules#"$bin "} ; ${neg_scene_plain#"$bin "} ; ${neg_scene_dr#"$bin "} ; ${dr_mesh#"$bin "} ; ${dr_capsules#"$bin "} ; ${dr_neg_mesh#"$bin "} ; $cycles_plain ; $cycles_dr ; $neg_cycles_plain ; $neg_cycles_dr ; ${images_evaluation#"$bin "} ; ${images_evaluation_mesh#"$bin "} ; ${neg_eval#"$bin "} ; ${neg_eval_scene#"$bin "} ; ${dr_eval#"$bin "} ; ${dr_neg_eval#"$bin "} ; $neg_cycles_eval"
echo "make_models: SSD detector (both renderers) done in $(( $(date +%s) - t2 )) s"
fi

echo "make_models: done in $(( $(date +%s) - t0 )) s"
