#!/usr/bin/env bash
# Two training arms at once on one GPU: an A/B at equal iterations when device time is too short
# for two runs one after the other (each arm gets about half the card; compare them per iteration,
# not per minute):
#   bash scripts/gpu_ab_session.sh OUT_DIR VARIANT TERRAIN RESUME CALL_SECONDS SUFFIX_A OVERRIDES_A SUFFIX_B OVERRIDES_B
# RESUME: "" (fresh runs) or "last" (each arm's newest checkpoint on this warm machine's logs/).
# OVERRIDES_X: train.py's --overrides values for that arm ("" for none), e.g.
#   bash scripts/gpu_ab_session.sh $OUT gimloco grid "" 585 _r3 "" _r3slow "estimator.learning_rate_scale=0.01"
# A fresh machine first runs gpu_tests/test_ppo_cuda.py (scripts/gpu_train_session.sh ONLY=gpu_tests)
# so that the arms replay PPO's step as a CUDA graph with TF32 only where that test passed.
# OUT_DIR ends with checks.tgz (if the tests ran) and, per arm, OUT_DIR/SUFFIX: scripts/train_chunk.sh's
# checkpoint and chunk.tgz (scripts/collect_chunk.sh reads them).
set -u
out=$1 variant=$2 terrain=$3 resume=$4 budget=$5
start=$(date +%s)
mkdir -p "$out"
if [ ! -f logs/graph_ok ]; then
  ONLY=gpu_tests bash scripts/gpu_train_session.sh "$out/g" "$variant" "$terrain" "" 0 1 > "$out/g.log" 2>&1
  cp "$out/g/checks.tgz" "$out/checks.tgz" 2>/dev/null; rm -rf "$out/g" "$out/g.log"
fi
graph_off=""; [ -f logs/graph_ok ] || graph_off="ppo.cuda_graph=false tf32_matmul=false"
echo "graph replay + TF32: $([ -z "$graph_off" ] && echo on || echo off)"
left=$(( budget - ($(date +%s) - start) - 110 ))   # train.py start-up + export + copying
[ "$left" -ge 90 ] || { echo "== $left s left: no training"; exit 0; }
minutes=$(python3 -c "print(round($left / 60, 2))")
arm() { local suffix=$1 ov="$2 $graph_off"
  if [ -n "${ov// /}" ]; then export TRAIN_ARGS="--overrides $ov"; else unset TRAIN_ARGS; fi
  RUN_SUFFIX=$suffix bash scripts/train_chunk.sh "$variant" "$terrain" 9000 "$minutes" "$out/$suffix" "$resume" \
    > "$out/$suffix.log" 2>&1
  echo "== arm $suffix (overrides: ${ov:-none}), exit $?"; tail -n 12 "$out/$suffix.log"; rm -f "$out/$suffix.log"; }
echo "== $left s left: two arms of $minutes minutes each"
arm "$6" "$7" & arm "$8" "$9" & wait
ls -la "$out" "$out"/* 2>/dev/null
