#!/usr/bin/env bash
# Two training arms at once on one GPU: an A/B at equal iterations when device time is too short
# for two runs one after the other (each arm gets about half the card; compare them per iteration,
# not per minute):
#   bash scripts/gpu_ab_session.sh OUT_DIR VARIANT TERRAIN RESUME CALL_SECONDS SUFFIX_A OVERRIDES_A SUFFIX_B OVERRIDES_B
# RESUME: "" (fresh runs) or "last" (each arm's newest checkpoint on this warm machine's logs/).
# OVERRIDES_X: train.py's --overrides values for that arm ("" for none), e.g.
#   bash scripts/gpu_ab_session.sh $OUT gimloco grid "" 585 _r3tied "estimator.learning_rate_scale=1" _r3 ""
# A fresh machine first runs gpu_tests/test_ppo_cuda.py (ONLY=gpu_tests); each arm is then
# scripts/gpu_train_session.sh with CHECKS=0, which turns graph replay + TF32 off unless that test
# passed. OUT_DIR ends with checks.tgz (if the tests ran) and, per arm, OUT_DIR/SUFFIX/checks.tgz
# and OUT_DIR/SUFFIX/train (scripts/collect_chunk.sh reads the latter).
set -u
out=$1 variant=$2 terrain=$3 resume=$4 budget=$5
start=$(date +%s)
mkdir -p "$out"
if [ ! -f logs/graph_ok ]; then
  ONLY=gpu_tests bash scripts/gpu_train_session.sh "$out/g" "$variant" "$terrain" "" 0 1 > "$out/g.log" 2>&1
  cp "$out/g/checks.tgz" "$out/checks.tgz" 2>/dev/null; rm -rf "$out/g" "$out/g.log"
fi
left=$(( budget - ($(date +%s) - start) ))
arm() { local suffix=$1
  if [ -n "${2// /}" ]; then export TRAIN_ARGS="--overrides $2"; else unset TRAIN_ARGS; fi
  RUN_SUFFIX=$suffix bash scripts/gpu_train_session.sh "$out/$suffix" "$variant" "$terrain" "$resume" "$left" 0 \
    > "$out/$suffix.log" 2>&1
  echo "== arm $suffix (overrides: ${2:-none}), exit $?"; tail -n 14 "$out/$suffix.log"; rm -f "$out/$suffix.log"; }
echo "== $left s left for two arms"
arm "$6" "$7" & arm "$8" "$9" & wait
ls -la "$out" "$out"/* 2>/dev/null
