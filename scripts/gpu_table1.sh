#!/usr/bin/env bash
# Table I at the paper's 4096 trials on the GPU machine, one policy at a time, each into its own
# report (a call cut short keeps the policies it finished):
#   bash scripts/gpu_table1.sh OUT_DIR SECONDS_PER_POLICY POLICY [POLICY ...]
# POLICY: results/training/RUN/policy.onnx (tracked, so nothing to carry; onnxruntime is staged) or
# results/training/RUN/checkpoint/model_N.pt (carried). Each report goes to OUT_DIR/table1_4096_RUN;
# merge them here with `python -m gimwarp.table1 --reports ...`. DEVICE, NUM_ENVS and EVAL_ARGS
# (more gimwarp.evaluate flags) change the run, for a short check on this CPU.
# On CUDA it first runs gpu_tests/test_evaluate_cuda.py (CUDA's cells equal the CPU's; an env per
# cell is freed with it; about 90 s) unless it passed on this machine for GIMWARP_COMMIT already
# (gpu_train_session.sh's gpu_eval check, or an earlier call), and evaluates nothing if it fails.
set -u
out=$1 limit=$2
shift 2
mkdir -p "$out"
if [ "${DEVICE:-cuda}" != cpu ]; then
  source scripts/gpu_eval_check.sh
  eval_check_passed "$out/gpu_eval.txt" || { echo "gpu_eval did not pass: no Table I on this device"; exit 1; }
fi
for p in "$@"; do
  run=$(basename "$(dirname "$p")")
  [ "$run" = checkpoint ] && run=$(basename "$(dirname "$(dirname "$p")")")
  echo "== $run: $p ($(date -u +%H:%M:%S))"
  # shellcheck disable=SC2086  # EVAL_ARGS: several flags
  timeout "$limit" python -m gimwarp.evaluate --checkpoint "$p" --device "${DEVICE:-cuda}" \
    --num-envs "${NUM_ENVS:-4096}" --out-dir "$out/table1_4096_$run" ${EVAL_ARGS:-} 2>&1 |
    grep -v '^Module' | tail -n 24
done
