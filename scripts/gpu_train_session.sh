#!/usr/bin/env bash
# One device call (10 min) that checks the CUDA-graph update and measures issues 5's and 6's
# figures, then spends what is left on a training chunk:
#   bash scripts/gpu_train_session.sh OUT_DIR VARIANT TERRAIN [RESUME_CHECKPOINT] [CALL_SECONDS] [CHECKS]
# CHECKS=1 (default) first measures the start-up with cold and warm caches (gimwarp.bench
# --no-throughput: first, while the fresh machine's file cache is cold too), then runs
# gpu_tests/test_ppo_cuda.py, gimwarp.bench at 4096 / 8192 / 16384
# envs (the env's default contacts, the project's heightfield collision) and at 4096 on MuJoCo
# Warp's guarded collision, and gimwarp.bench_learning's Table IV (4 variants, graph replay + TF32)
# into OUT_DIR/checks/; training then replays PPO's minibatch step as a CUDA graph with TF32 matmuls
# only if that test passed (OUT_DIR/checks/graph.txt says which). CHECKS=0 goes straight to training
# with the graph on if logs/graph_ok exists from an earlier call (the warm machine's disk).
# ONLY=NAME,NAME runs those checks alone (startup, gpu_tests, gpu_eval, kl, bench, bench_learning,
# render, bench_guard).
# Training: scripts/train_chunk.sh into OUT_DIR/train (RUN_SUFFIX, and TOTAL_MINUTES for a run's
# budget across calls, as exported by the caller).
set -u
out=$1 variant=$2 terrain=$3 resume=${4:-} budget=${5:-585} checks=${6:-1}
start=$(date +%s)
mkdir -p "$out/checks"
marker=logs/graph_ok   # git-ignored: kept on the warm machine between calls ($OUT is not)
built=logs/env_built   # the commit whose env was built on this machine (Warp's kernel cache holds its kernels)
mkdir -p logs
if [ "$checks" = 1 ]; then
  rm -f "$marker"
  nvidia-smi -L > "$out/checks/card.txt" 2>&1
  echo "${GIMWARP_COMMIT:-unknown}" > "$out/checks/commit.txt"
  check() { local name=$1 limit=$2; shift 2
    [ -n "${ONLY:-}" ] && [[ ",$ONLY," != *",$name,"* ]] && return 0   # ONLY=gpu_tests,bench: a short call
    echo "== $name: $*" | tee -a "$out/checks/commands.txt"
    timeout "$limit" "$@" 2>&1 | grep -v '^Module' > "$out/checks/$name.txt"; tail -n "${TAIL:-4}" "$out/checks/$name.txt"
    tar -C "$out" -czf "$out/checks.tgz" checks; }  # after each: a call cut short still returns the rest
  TAIL=4 check startup 240 python -m gimwarp.bench --device cuda --no-throughput \
    --json-out "$out/checks/startup.json"
  check gpu_tests 150 python -m pytest -q -rA -p no:cacheprovider gpu_tests/test_ppo_cuda.py
  # gimwarp.evaluate on CUDA (a short rollout against the CPU's; an env per cell freed with it):
  # the check before a 4096-trial Table I there (its CPU side compiles the env's modules one at a time
  # with Warp's CPU compiler: minutes, not seconds)
  source scripts/gpu_eval_check.sh
  check gpu_eval 300 "${eval_check_cmd[@]}"
  # passed: gpu_table1.sh on this machine and commit need not run it again
  eval_check_recorded "$out/checks/gpu_eval.txt" 2>/dev/null || true
  # the graph replay goes into training if its own test passed (-rA lists each test's outcome;
  # nothing when ONLY skips the check)
  if grep -q "^PASSED gpu_tests/test_ppo_cuda.py::test_graph_replayed_update_matches_the_eager_one" \
      "$out/checks/gpu_tests.txt" 2>/dev/null; then
    touch "$marker"
  fi
  # the learning-rate schedule's inputs: the defaults, eager float32 and two estimator settings
  # (session 19's run held the rate at its floor; scripts/probe_kl.py says why this is asked)
  TAIL=24 check kl 280 python scripts/probe_kl.py --iterations 40 --out-dir logs/kl
  TAIL=8 check bench 200 python -m gimwarp.bench --device cuda --num-envs 4096 8192 16384 --steps 100 \
    --no-startup --json-out "$out/checks/bench.json"
  graph=(--no-cuda-graph --no-tf32); [ -f "$marker" ] && graph=(--cuda-graph --tf32)
  TAIL=8 check bench_learning 170 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 \
    --variants gimloco himloco himloco_tcn ppo "${graph[@]}" --json-out "$out/checks/bench_learning.json"
  # gimwarp.play on the GPU machine: its image has no OpenGL library; glvnd's EGL front end travels
  # in .gl (scripts/fetch_gl_debs.sh; the call carries ".gl" beside ".devstage/b"), the NVIDIA
  # driver's vendor file is named where it lies. Prints the backend and a tile's cost, 12 m and all.
  check render 90 bash -c 'for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
    v=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json; [ -f $v ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$v
    MUJOCO_GL=egl python scripts/probe_render_cost.py --radii 12 0 --frames 2'
  check bench_guard 90 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 100 --no-startup \
    --no-project-hfield-collision --json-out "$out/checks/bench_guard.json"
fi
if [ -f "$marker" ]; then  # both are train.py's defaults
  echo "graph replay + TF32: on" | tee "$out/checks/graph.txt"
else
  # one --overrides flag (a second would replace the first): joined to the caller's, which must
  # then come last in TRAIN_ARGS
  if [[ "${TRAIN_ARGS:-}" == *--overrides* ]]; then
    export TRAIN_ARGS="$TRAIN_ARGS ppo.cuda_graph=false tf32_matmul=false"
  else
    export TRAIN_ARGS="${TRAIN_ARGS:-} --overrides ppo.cuda_graph=false tf32_matmul=false"
  fi
  echo "graph replay + TF32: off (gpu_tests/test_ppo_cuda.py did not pass)" | tee "$out/checks/graph.txt"
fi
# train.py's start-up, export and copying: 110 s on a machine whose kernel cache may be empty (a
# cold build took 71 s, session 21); 40 s once an env was built here (session 21's three calls each
# ended about 90 s inside their budget with the 110 s reserve).
# A later call with other code compiles anew: the short reserve only for the same commit.
reserve=110
[ -n "${GIMWARP_COMMIT:-}" ] && [ "$(cat "$built" 2>/dev/null)" = "$GIMWARP_COMMIT" ] && reserve=40
left=$(( budget - ($(date +%s) - start) - reserve ))
echo "== $left s left for training"
if [ "$left" -ge 90 ]; then
  minutes=$(python3 -c "print(round($left / 60, 2))")
  bash scripts/train_chunk.sh "$variant" "$terrain" 9000 "$minutes" "$out/train" "$resume" \
    && echo "${GIMWARP_COMMIT:-}" > "$built"
fi
tar -C "$out" -czf "$out/checks.tgz" checks && rm -rf "$out/checks"  # the device tool returns <= 8 files
ls -la "$out" "$out/train" 2>/dev/null || true
