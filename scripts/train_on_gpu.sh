#!/usr/bin/env bash
# Train the `field` preset (448x256, 60 queries: the model fields of many narrow rows need) on one CUDA GPU
# in one sitting, on a machine that has PyTorch, OpenCV and SciPy and may have no network: the training
# images are synthesized there on every core, the run stops cleanly after MINUTES, and OUT receives
# field.pt (the best weights alone, about 14 MB, as `rowdetr export` writes them), best.pt and last.pt
# (with the optimizer: resumable with --resume), history.json and the log.
#
#   bash scripts/train_on_gpu.sh OUT [MINUTES]
#
# TRAIN_COUNT, MIX_COUNT, VAL_COUNT, EPOCHS (the cosine schedule's length: fit it to what MINUTES allow),
# DEVICE (default cuda), BATCH_SIZE and PYTHON override the defaults;
# DEVICE=cpu with small counts runs the same steps on a CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/train_on_gpu.sh OUT [MINUTES]}
minutes=${2:-8}
train_count=${TRAIN_COUNT:-12000}
mix_count=${MIX_COUNT:-2000}
val_count=${VAL_COUNT:-200}
device=${DEVICE:-cuda}
batch_size=${BATCH_SIZE:-32}
epochs=${EPOCHS:-20}
python=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
rowdetr() { "$python" -m rowdetr.cli "$@"; }

# Seeds 7,000,000 and up: apart from every training, validation and evaluation set the repository names.
work=$(mktemp -d "${TMPDIR:-/tmp}/rowdetr-gpu.XXXXXX")
parts=$(nproc)
per_part=$(( (train_count + parts - 1) / parts ))
echo "synthesizing $train_count field images in $parts processes, and $val_count for validation"
for part in $(seq 0 $((parts - 1))); do
  rowdetr synth --preset field --count "$per_part" --seed $((7000000 + part * per_part)) \
      --out "$work/part$part" >"$work/synth$part.log" 2>&1 &
done
rowdetr synth --preset field --count "$val_count" --seed 7900000 --out "$work/val" >"$work/synth-val.log" 2>&1 &
wait
mkdir -p "$work/train/images" "$work/train/labels"
for part in $(seq 0 $((parts - 1))); do
  for kind in images labels; do
    for file in "$work/part$part/$kind"/*; do ln -s "$file" "$work/train/$kind/p${part}_$(basename "$file")"; done
  done
done

mkdir -p "$out"
rowdetr train --preset field --data "$work/train" --val "$work/val" --out "$out" --device "$device" \
    --batch-size "$batch_size" --epochs "$epochs" --workers "$parts" --mix "mixed:$mix_count" --max-minutes "$minutes" \
    2>&1 | tr '\r' '\n' | grep --line-buffered -v 'batch/s\|s/batch' | tee "$out/train.log"
rowdetr export "$out/best.pt" "$out/field.pt"
rm -rf "$work"
