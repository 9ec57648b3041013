#!/usr/bin/env bash
# Human heads that hold across sources (issue #19, item 1): the bundled psb19's Human heads (one per
# member) trained further on PSB's 16 humans plus SCAPE and/or FAUST humans (../shared/data/human_other,
# PSB Human label names), the rest of the network frozen (`sfcn finetune --categories Human --add-shapes`).
# The bundled psb19 of 2026-12-23 is RUNS/psb_both.safetensors made from the file before it; to repeat it:
#   git show 7964ff3:resources/models/psb19.safetensors > runs/psb19_before.safetensors
#   MODEL=runs/psb19_before.safetensors bash scripts/train_human_head.sh
# Three runs: PSB + SCAPE (scored on FAUST), PSB + FAUST (scored on SCAPE), and PSB + both, the candidate
# (scored on PSB's humans, which the trunk and the heads were trained on: optimistic). Each run's
# `sfcn eval` report is written beside it; bundled model's figures come from the same command.
# The other 18 categories' heads and the shared layers are copied unchanged.
#
#   bash scripts/train_human_head.sh [RUNS]        # EPOCHS=10 LR=1e-3 (the defaults)
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs/human}
PY=${PY:-.venv/bin/python}
MODEL=${MODEL:-resources/models/psb19.safetensors}
OTHER=${OTHER:-../shared/data/human_other/Human}
PSB=${PSB:-../shared/data/psb}
EPOCHS=${EPOCHS:-10}
LR=${LR:-1e-3}
sfcn() { nice "$PY" -m sfcn_core.cli "$@"; }

# one folder per source (links to the files): a folder's name is its shapes' category
for src in scape faust; do
  mkdir -p "$RUNS/data/$src/Human"
  for f in "$OTHER/${src}__"*; do ln -sf "$(realpath "$f")" "$RUNS/data/$src/Human/"; done
done

sfcn eval "$RUNS/data/faust" --model "$MODEL" --json "$RUNS/bundled_faust.json" >/dev/null
sfcn eval "$RUNS/data/scape" --model "$MODEL" --json "$RUNS/bundled_scape.json" >/dev/null
sfcn eval "$PSB" --categories Human --model "$MODEL" --json "$RUNS/bundled_psb.json" >/dev/null

run() {  # run NAME SCORE_ON ADD...: fine-tune on PSB + ADD, score on SCORE_ON
  local name=$1 on=$2
  shift 2
  local adds=()
  for a in "$@"; do adds+=("$RUNS/data/$a"); done
  [ -f "$RUNS/$name.safetensors" ] || sfcn finetune "$MODEL" -o "$RUNS/$name.safetensors" --dataset "$PSB" \
      --categories Human --add-shapes "${adds[@]}" --epochs "$EPOCHS" --lr "$LR" --threads 1 --progress none
  sfcn eval "$on" --categories Human --model "$RUNS/$name.safetensors" --json "$RUNS/${name}_eval.json" >/dev/null
}
run psb_scape "$RUNS/data/faust" scape
run psb_faust "$RUNS/data/scape" faust
run psb_both "$PSB" scape faust
echo "candidate: $RUNS/psb_both.safetensors"
