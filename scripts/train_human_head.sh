#!/usr/bin/env bash
# Human heads that hold across sources (issue #19, item 1): psb19's PSB-only Human heads (one per member, the
# file of commit 1803c57, unchanged until 7964ff3) trained further on PSB's 16 humans plus SCAPE and/or FAUST
# humans (../shared/data/human_other, PSB Human label names), the rest of the network frozen (`sfcn finetune
# --categories Human --add-shapes`). The SCAPE/FAUST labels are used away from their part boundaries only
# (scripts/mask_label_borders.py: a band of 0.03 sqrt(area) around every boundary and 0.08 around the
# torso/upper-leg one is left unlabelled), because they were mapped from MeshCNN's 8 ids and draw the
# boundaries, the hip's most, a little differently from PSB's.
# Runs (each scored with its category given, `sfcn eval`; reports beside them):
#   psb_scape: PSB + SCAPE, scored on FAUST;   psb_faust: PSB + FAUST, scored on SCAPE  (held out by source)
#   half_a / half_b: 8 PSB humans + SCAPE + FAUST, scored on the other 8 PSB humans (the trunk and the
#     starting heads saw those 8, so optimistic; it compares trainings, it is not a held-out figure)
#   psb_both: PSB + SCAPE + FAUST, the candidate (scored on PSB's humans, its training shapes)
# The other 18 categories' heads and the shared layers are copied unchanged (scripts/check_heads_unchanged.py).
#
#   bash scripts/train_human_head.sh [RUNS]        # EPOCHS=10 LR=1e-3 (the defaults); MODEL=... to start elsewhere
#   MASK=none bash scripts/train_human_head.sh runs/human_unmasked      # the sources' labels as they are
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs/human}
PY=${PY:-.venv/bin/python}
OTHER=${OTHER:-../shared/data/human_other}
PSB=${PSB:-../shared/data/psb}
EPOCHS=${EPOCHS:-10}
LR=${LR:-1e-3}
MASK=${MASK:---width 0.03 --pair torso upperleg 0.08}
sfcn() { nice "$PY" -m sfcn_core.cli "$@"; }
mkdir -p "$RUNS"
if [ -z "${MODEL:-}" ]; then
  MODEL=$RUNS/psb19_psb_heads.safetensors
  [ -f "$MODEL" ] || git show 1803c57:resources/models/psb19.safetensors > "$MODEL"
fi

# the sources as they are (scored on) and masked (trained on); a folder's name is its shapes' category
for src in scape faust; do
  mkdir -p "$RUNS/data/$src/Human"
  for f in "$OTHER/Human/${src}__"*; do ln -sf "$(realpath "$f")" "$RUNS/data/$src/Human/"; done
  if [ "$MASK" = none ]; then
    mkdir -p "$RUNS/data/masked_$src/Human"
    for f in "$OTHER/Human/${src}__"*; do ln -sf "$(realpath "$f")" "$RUNS/data/masked_$src/Human/"; done
  else
    # shellcheck disable=SC2086
    "$PY" scripts/mask_label_borders.py "$OTHER" "$RUNS/data/masked_$src" --only "${src}__" $MASK
  fi
done
# two halves of PSB's humans, each with both masked sources, for --shapes
halves=("1 3 5 8 10 14 16 18" "4 6 9 13 15 17 19 20")
for h in 0 1; do
  train=$RUNS/data/half_$h/Human test=$RUNS/data/half_${h}_test/Human
  mkdir -p "$train" "$test"
  for i in ${halves[$h]}; do ln -sf "$(realpath "$PSB/Human/$i.off")" "$(realpath "$PSB/Human/${i}_labels.txt")" "$train/"; done
  for i in ${halves[$((1 - h))]}; do ln -sf "$(realpath "$PSB/Human/$i.off")" "$(realpath "$PSB/Human/${i}_labels.txt")" "$test/"; done
  for src in scape faust; do ln -sf "$(realpath "$RUNS/data/masked_$src/Human")"/* "$train/"; done
done

for on in faust scape; do
  [ -f "$RUNS/start_$on.json" ] || sfcn eval "$RUNS/data/$on" --model "$MODEL" --json "$RUNS/start_$on.json" >/dev/null
done

tune() {  # tune NAME ARGS...: fine-tune the Human heads of $MODEL
  local name=$1
  shift
  [ -f "$RUNS/$name.safetensors" ] || sfcn finetune "$MODEL" -o "$RUNS/$name.safetensors" --categories Human \
      --epochs "$EPOCHS" --lr "$LR" --threads 1 --progress none "$@"
}
score() {  # score NAME FOLDER TAG
  [ -f "$RUNS/${1}_on_$3.json" ] || sfcn eval "$2" --categories Human --model "$RUNS/$1.safetensors" \
      --json "$RUNS/${1}_on_$3.json" >/dev/null
}
tune psb_scape --dataset "$PSB" --add-shapes "$RUNS/data/masked_scape"; score psb_scape "$RUNS/data/faust" faust
tune psb_faust --dataset "$PSB" --add-shapes "$RUNS/data/masked_faust"; score psb_faust "$RUNS/data/scape" scape
for h in 0 1; do
  tune "half_$h" --shapes "$RUNS/data/half_$h"; score "half_$h" "$RUNS/data/half_${h}_test" "psb_other_half"
done
tune psb_both --dataset "$PSB" --add-shapes "$RUNS/data/masked_scape" "$RUNS/data/masked_faust"
score psb_both "$PSB" psb
echo "candidate: $RUNS/psb_both.safetensors"
