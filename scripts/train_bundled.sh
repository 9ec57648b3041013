#!/usr/bin/env bash
# Train the bundled joint model over the 19 PSB categories, and the 4 cross-validation fold models its
# model card reports, two jobs at a time (one per core, one torch thread each). Resumable: re-running
# continues every unfinished job where it stopped (sfcn train --resume).
#
#   bash scripts/train_bundled.sh [DATASET] [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
DATASET=${1:-../shared/data/psb}
RUNS=${2:-runs}
PY=.venv/bin/python
COMMON=(--epochs "${EPOCHS:-32}" --width 0.5 --work-faces 4000 --augment 2 --lr-schedule cosine --threads 1 --seed 0 --half --progress none)

$PY scripts/prepare_dataset.py "$DATASET" --work-faces 4000 --augment 2 --workers 2

job() {  # job NAME [extra args]: train, or resume an interrupted run
  local name=$1; shift
  local out="$RUNS/$name"
  local resume=()
  [ -f "$out/state.json" ] && resume=(--resume)
  mkdir -p "$out"
  $PY -m sfcn_core.cli train "$DATASET" --out "$out" "${COMMON[@]}" "$@" "${resume[@]}" >>"$out/log.txt" 2>&1
}

job final & job fold0 --folds 4 --fold 0 & wait
job fold1 --folds 4 --fold 1 & job fold2 --folds 4 --fold 2 & wait
job fold3 --folds 4 --fold 3
