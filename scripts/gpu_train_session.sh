#!/usr/bin/env bash
# One device call (10 min) that checks the CUDA-graph update and times the guard inside the captured
# step, then spends the rest on a training chunk:
#   bash scripts/gpu_train_session.sh OUT_DIR VARIANT TERRAIN [RESUME_CHECKPOINT] [CALL_SECONDS] [CHECKS]
# CHECKS=1 (default) first runs gpu_tests/test_ppo_cuda.py, scripts/probe_callback_cost.py, and
# gimwarp.profile and gimwarp.bench with --project-hfield-collision at 4096 envs (OUT_DIR/checks/);
# training then replays PPO's minibatch step as a CUDA graph with TF32 matmuls only if that test
# passed (OUT_DIR/checks/graph.txt says which). CHECKS=0 goes straight to training
# with the graph on if OUT_DIR/../graph_ok exists from an earlier call (the warm machine's disk).
# Training: scripts/train_chunk.sh into OUT_DIR/train (RUN_SUFFIX as exported by the caller).
set -u
out=$1 variant=$2 terrain=$3 resume=${4:-} budget=${5:-585} checks=${6:-1}
start=$(date +%s)
mkdir -p "$out/checks"
marker=$(dirname "$out")/graph_ok
if [ "$checks" = 1 ]; then
  nvidia-smi -L > "$out/checks/card.txt" 2>&1
  timeout 150 python -m pytest -q -p no:cacheprovider gpu_tests/test_ppo_cuda.py > "$out/checks/gpu_tests.txt" 2>&1
  rc=$?
  tail -n 3 "$out/checks/gpu_tests.txt"
  if [ "$rc" = 0 ]; then touch "$marker"; fi
  timeout 170 python scripts/probe_callback_cost.py --num-envs 4096 --steps 30 2>&1 | grep -v '^Module' \
    > "$out/checks/probe_callback_cost.txt"
  tail -n 8 "$out/checks/probe_callback_cost.txt"
  timeout 120 python -m gimwarp.profile --device cuda --num-envs 4096 --steps 20 --top 25 \
    --project-hfield-collision --json-out "$out/checks/profile_project.json" 2>&1 | grep -v '^Module' \
    > "$out/checks/profile_project.txt"
  timeout 150 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 50 --no-startup \
    --project-hfield-collision --json-out "$out/checks/bench_project.json" 2>&1 | grep -v '^Module' \
    > "$out/checks/bench_project.txt"
  tail -n 3 "$out/checks/bench_project.txt"
fi
if [ -f "$marker" ]; then
  export TRAIN_ARGS="${TRAIN_ARGS:-} --overrides ppo.cuda_graph=true tf32_matmul=true"
  echo "graph replay + TF32: on" | tee "$out/checks/graph.txt"
else
  echo "graph replay + TF32: off (gpu_tests/test_ppo_cuda.py did not pass)" | tee "$out/checks/graph.txt"
fi
left=$(( budget - ($(date +%s) - start) - 110 ))   # train.py start-up + export + copying
echo "== $left s left for training"
if [ "$left" -ge 90 ]; then
  minutes=$(python3 -c "print(round($left / 60, 2))")
  bash scripts/train_chunk.sh "$variant" "$terrain" 9000 "$minutes" "$out/train" "$resume" || true
fi
tar -C "$out" -czf "$out/checks.tgz" checks && rm -rf "$out/checks"
ls -la "$out" "$out/train" 2>/dev/null || true
