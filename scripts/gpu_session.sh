#!/usr/bin/env bash
# One device call (10 min) that does the most with it: the GPU figures of part 1, then a flat-ground
# gimloco training chunk in whatever time is left (start-up and copying allowed for).
# Usage on a CUDA machine: bash scripts/gpu_session.sh OUT_DIR [CALL_SECONDS]
# The device tool brings back at most 8 files from $OUT (the rest is lost with the machine), so the
# end packs everything but the checkpoints into OUT_DIR/session.tgz.
set -u
out=${1:-gpu_session}
budget=${2:-590}
start=$(date +%s)
bash scripts/gpu_figures.sh "$out/figures" 1
left=$(( budget - ($(date +%s) - start) - 100 ))   # train.py start-up (~60 s) + export + copy
echo "== $left s left for training"
if [ "$left" -ge 90 ]; then
  minutes=$(python3 -c "print(round($left / 60, 2))")
  bash scripts/train_chunk.sh gimloco flat 5000 "$minutes" "$out/flat" || true
fi
# At most 8 files come back: one tarball of everything small, the checkpoints (16 MiB each) beside it.
find "$out" -name 'model_*.pt' -exec mv {} "$out"/ \;
( cd "$out" && tar -czf session.tgz --exclude='model_*.pt' --exclude=session.tgz . ) \
  && find "$out" -mindepth 1 ! -name session.tgz ! -name 'model_*.pt' -delete
ls -la "$out"
