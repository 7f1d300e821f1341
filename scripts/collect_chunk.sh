#!/usr/bin/env bash
# Keep what one train_chunk.sh chunk brought back from the GPU machine:
#   bash scripts/collect_chunk.sh CHUNK_OUT_DIR RUN_NAME
# TensorBoard events (added to the earlier chunks' files, gzipped), config.yaml, run_info.json (one per
# chunk: card, commit, command), train.log (gzipped), the exported policy and its rendering (PLAY=1) go to results/training/RUN_NAME
# (committed; `python -m gimwarp.tables --runs results/training` reads them); the checkpoint (no env
# state, ~10 MB) replaces the run's previous one in results/training/RUN_NAME/checkpoint/, git-ignored
# (the device README: checkpoints stay out of git); the next chunk's call carries it from there.
set -euo pipefail
src=$1 name=$2
if [ -f "$src/chunk.tgz" ]; then  # train_chunk.sh's packed output (files_at is read-only: unpack a copy)
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
  cp "$src"/model_*.pt "$work"/
  tar -C "$work" -xzf "$src/chunk.tgz"
  src=$work
fi
dst=results/training/$name ckpt=results/training/$name/checkpoint
mkdir -p "$dst" "$ckpt"
tar -C "$dst" -xzf "$src/events.tgz"
# gzipped in results/ (4x smaller: the tree travels to every device call, 64 MiB in all); gimwarp.tables
# reads them so; `gunzip -k` one for TensorBoard. A newer chunk's copy of a file replaces the old.
for f in "$dst"/events.out.tfevents.*; do [[ $f == *.gz ]] || gzip -f "$f"; done
cp "$src/config.yaml" "$dst/"
it=$(ls "$src"/model_*.pt | sed -E 's/.*model_([0-9]+)\.pt/\1/' | sort -n | tail -n 1)
cp "$src/run_info.json" "$dst/run_info_to_$it.json"
gzip -c "$src/train.log" > "$dst/train_to_$it.log.gz"
for f in policy.onnx gim.json play.gif tracking.png play.log; do [ -f "$src/$f" ] && cp "$src/$f" "$dst/"; done
rm -f "$ckpt"/model_*.pt
cp "$src/model_$it.pt" "$ckpt/"
echo "$dst: events $(ls "$dst" | grep -c events) file(s); checkpoint $ckpt/model_$it.pt"
