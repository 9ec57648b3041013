#!/usr/bin/env bash
# Train the COSEG model (resources/models/README.md, "Bundled model: coseg.safetensors", has its card):
# the 4 cross-validation fold models of MeshCNN's COSEG train split (Vases, Chairs, Aliens; 4 folds
# stratified by category, seed 0), one joint SFCN each, all four at once (one torch thread each). The
# model is their ensemble (`sfcn ensemble`); each shape's cross-validated figure comes from the one
# fold model that did not see it (scripts/crossval_report.py). No simplification: --work-faces 4000 is above
# every COSEG mesh's face count (1,000-1,500), and the preparation is psb19's, so a mesh segmented without a
# category is prepared once for both models.
# The loss weighs every face alike (--loss uniform, LOSS=area for the area-weighted one): the figure COSEG
# is compared on is the per-face accuracy. EPOCHS (default 24; the trial model of 2026-12-18 had 8).
# Then every fold model gets its per-category heads (`sfcn finetune`, into RUNS/ft/fold<I>, two at a
# time, HEAD_EPOCHS passes over each category's training shapes, with the loss the fold was trained with;
# HEADS=0 skips them). The bundled model is the ensemble of RUNS/ft/fold* (or of RUNS/fold* without heads),
# scored by scripts/crossval_report.py on RUNS/ft (resources/models/README.md lists the commands).
# Resumable: re-running continues every unfinished fold where it stopped (sfcn train --resume) and
# gives heads to the folds that have none yet.
#
#   bash scripts/train_coseg.sh [DATASET] [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
DATASET=${1:-../shared/data/coseg}
RUNS=${2:-runs/coseg}
PY=${PY:-.venv/bin/python}
EPOCHS=${EPOCHS:-24}
COMMON=(--epochs "$EPOCHS" --width 0.5 --work-faces 4000 --augment 1 --lr-schedule cosine --threads 1 --seed 0 --loss "${LOSS:-uniform}"
        --init-seed 0 --half --progress none --extra-features sdf curvature)

$PY scripts/prepare_dataset.py "$DATASET" --work-faces 4000 --augment 1 --workers 2 --extra-features sdf curvature

finished() {  # finished NAME: its state records the last epoch
  $PY -c "import json, sys; sys.exit(json.load(open(sys.argv[1]))['epoch'] < int(sys.argv[2]))" \
      "$RUNS/$1/state.json" "$EPOCHS" 2>/dev/null
}

job() {  # job FOLD: train, or resume an interrupted run
  local name=fold$1
  local out="$RUNS/$name"
  local resume=()
  finished "$name" && return 0
  [ -f "$out/state.json" ] && resume=(--resume)
  mkdir -p "$out"
  nice $PY -m sfcn_core.cli train "$DATASET" --out "$out" "${COMMON[@]}" --folds 4 --fold "$1" "${resume[@]}" \
      >>"$out/log.txt" 2>&1
}

for fold in 0 1 2 3; do job "$fold" & done
status=0
for pid in $(jobs -p); do wait "$pid" || status=1; done
for fold in 0 1 2 3; do
  finished "fold$fold" || { echo "$RUNS/fold$fold did not finish: see its log.txt; re-run to resume" >&2; status=1; }
done
[ $status = 0 ] || exit $status
[ "${HEADS:-1}" = 0 ] && exit 0

heads() {  # heads FOLD: per-category heads for a finished fold run (a new file; the run's own is kept)
  local out="$RUNS/ft/fold$1"
  [ -f "$out/model.safetensors" ] && return 0
  mkdir -p "$out"
  nice $PY -m sfcn_core.cli finetune "$RUNS/fold$1/model.safetensors" -o "$out/model.safetensors" \
      --epochs "${HEAD_EPOCHS:-3}" --lr 1e-3 --threads 1 --progress jsonl >"$out/log.jsonl" 2>"$out/err.log"
}
for fold in 0 1 2 3; do
  if [ "$(jobs -rp | wc -l)" -ge 2 ]; then wait -n || true; fi
  heads "$fold" &
done
for pid in $(jobs -p); do wait "$pid" || status=1; done
for fold in 0 1 2 3; do
  [ -f "$RUNS/ft/fold$fold/model.safetensors" ] || { echo "$RUNS/ft/fold$fold: fine-tuning failed, see its err.log" >&2; status=1; }
done
exit $status
