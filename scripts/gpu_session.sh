#!/usr/bin/env bash
# One device call (10 min) that does the most with it: the GPU figures of part 1, then a flat-ground
# gimloco training chunk in whatever time is left (start-up and copying allowed for).
# Usage on a CUDA machine: bash scripts/gpu_session.sh OUT_DIR [CALL_SECONDS]
# The device tool brings back at most 8 files from $OUT (the rest is lost with the machine): what
# comes back is OUT_DIR/figures.tgz and OUT_DIR/flat/{chunk.tgz,model_<it>.pt}.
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
# At most 8 files come back: the figures as one tarball; train_chunk.sh packed its own output.
tar -C "$out" -czf "$out/figures.tgz" figures && rm -rf "$out/figures"
ls -la "$out" "$out/flat" 2>/dev/null || true
