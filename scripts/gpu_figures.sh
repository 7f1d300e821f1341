#!/usr/bin/env bash
# The GPU figures NOTES.md reports, in parts that each fit one 10-minute device call.
# Usage on a CUDA machine: bash scripts/gpu_figures.sh OUT_DIR [1|2|3|4|5|6|all|short]
#   part 1: env throughput vs raw physics, GIM update, Table IV learning times, per-kernel profile
#   part 2: cost of leg collisions, heightfield resolution and MuJoCo Warp's capacities; graph-capture tests
#   part 3: comparisons parts 1 and 2 left across runs, each in one call: cold start-up with the
#           parallel precompile against Warp's lazy compile; default / 0.1 m / no legs at 4096 envs
#   part 4: the GIM kernel against its previous form; Table IV over more iterations, with GIMPPO's
#           sync-free update and with rsl-rl's loop
#   part 5: what parts 3 and 4 owe on a warm machine, in one call: the GIM kernel, Table IV in both
#           update modes, default / 0.1 m / no legs side by side (start-up pairs need part 3)
#   part 6: what part 5 could not time: gpu_tests (the sync-free update on CUDA included), then
#           Table IV with GIMPPO's sync-free update, with rsl-rl's loop and with the update's
#           minibatch step replayed as a CUDA graph, in one call
#   part 8: part 7 without TF32 and the 16384-env GIM row, in about 6 minutes
#   part 9: part 8's learning half after the sample fix (afcd921), then bench_gim at 16384 / 65536
#   part 10: env throughput with and without the heightfield contact guard, and the kernel profile
#   part 11: the guard on / off / the project collision at 4096 envs, the graph-replay tests, Table IV graph / graph + TF32, < 10 min
#   part 12: bench_gim at 4096 / 16384 / 65536 with the ring-prefetch kernels, then the cold and warm start-up at 4096
#   part 7: part 6 in under 10 minutes, with the tiled GIM kernel (bench_gim times the
#           thread-store one beside it) and TF32 matmuls on top of the graph replay
set -u
out=${1:-gpu_figures}
part=${2:-all}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/card.txt"
# GIMWARP_COMMIT first: the device copy's .git can lag the working tree that travelled with the call.
(if [ -n "${GIMWARP_COMMIT:-}" ]; then echo "$GIMWARP_COMMIT"; else git rev-parse HEAD 2>/dev/null || echo unknown; fi) | tee "$out/commit.txt"
run() { local name=$1 limit=$2; shift 2; echo "== $name: $*"; timeout "$limit" "$@" 2>&1 | grep -v '^Module' > "$out/$name.log"; tail -n 16 "$out/$name.log"; }
if [ "$part" = 1 ] || [ "$part" = all ]; then
  run bench_env 200 python -m gimwarp.bench --device cuda --num-envs 4096 8192 16384 --steps 150 --no-startup --json-out "$out/bench_env.json"
  run bench_gim 80 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml
  run bench_learning 180 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --json-out "$out/bench_learning.json"
  run profile 90 python -m gimwarp.profile --device cuda --num-envs 4096 --steps 20 --json-out "$out/profile.json"
fi
if [ "$part" = short ]; then  # part 1 in about 5 minutes, for a session's last minutes of device time
  run bench_env 150 python -m gimwarp.bench --device cuda --num-envs 4096 8192 16384 --steps 100 --no-startup --json-out "$out/bench_env.json"
  run bench_gim 50 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml --num-envs 4096 16384
  run bench_learning 110 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 1 --variants gimloco himloco himloco_tcn ppo --json-out "$out/bench_learning.json"
fi
if [ "$part" = 3 ]; then
  # Start-up first: each runs in a fresh process with an empty kernel cache of its own.
  run startup_parallel 200 python -m gimwarp.bench --device cuda --num-envs 256 --steps 5 --json-out "$out/startup_parallel.json"
  run startup_lazy 200 python -m gimwarp.bench --device cuda --num-envs 256 --steps 5 --compile-workers 1 --json-out "$out/startup_lazy.json"
  for v in default res01 nolegs; do
    case $v in default) extra=();; res01) extra=(--resolution 0.1);; nolegs) extra=(--no-leg-collisions);; esac
    run "bench3_$v" 200 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 300 --no-startup "${extra[@]}" --json-out "$out/bench3_$v.json"
  done
fi
if [ "$part" = 4 ]; then
  run bench_gim4 80 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml
  run bench_learning4 200 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 5 --json-out "$out/bench_learning4.json"
  run bench_learning4_rslrl 200 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 5 --variants gimloco himloco ppo --no-device-lr --json-out "$out/bench_learning4_rslrl.json"
fi
if [ "$part" = 5 ]; then
  run bench_gim5 60 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml
  run bench_learning5 150 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3 --variants gimloco himloco himloco_tcn ppo --json-out "$out/bench_learning5.json"
  run bench_learning5_rslrl 120 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3 --variants gimloco himloco ppo --no-device-lr --json-out "$out/bench_learning5_rslrl.json"
  for v in default res01 nolegs; do
    case $v in default) extra=();; res01) extra=(--resolution 0.1);; nolegs) extra=(--no-leg-collisions);; esac
    run "bench5_$v" 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 150 --no-startup "${extra[@]}" --json-out "$out/bench5_$v.json"
  done
fi
if [ "$part" = 6 ]; then
  run gpu_tests6 150 python -m pytest -q -x -p no:cacheprovider gpu_tests
  run bench_learning6 200 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3 --variants gimloco himloco himloco_tcn ppo --json-out "$out/bench_learning6.json"
  run bench_learning6_rslrl 120 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3 --variants gimloco himloco ppo --no-device-lr --json-out "$out/bench_learning6_rslrl.json"
  run bench_learning6_graph 150 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 3 --variants gimloco himloco himloco_tcn ppo --cuda-graph --json-out "$out/bench_learning6_graph.json"
fi
if [ "$part" = 7 ]; then
  # limits sized for a cold kernel cache: the first env build compiles everything
  run gpu_tests7 100 python -m pytest -q -x -p no:cacheprovider gpu_tests/test_ppo_cuda.py gpu_tests/test_capture_gim.py
  run bench_gim7 100 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml
  run bench_learning7 170 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --json-out "$out/bench_learning7.json"
  run bench_learning7_graph 90 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --cuda-graph --json-out "$out/bench_learning7_graph.json"
  run bench_learning7_graph_tf32 120 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco himloco_tcn ppo --cuda-graph --tf32 --json-out "$out/bench_learning7_graph_tf32.json"
fi
if [ "$part" = 8 ]; then  # part 7 without TF32, for a call of about 6 minutes
  run gpu_tests8 80 python -m pytest -q -x -p no:cacheprovider gpu_tests/test_ppo_cuda.py gpu_tests/test_capture_gim.py
  run bench_gim8 90 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml --num-envs 4096 65536
  run bench_learning8 150 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --json-out "$out/bench_learning8.json"
  run bench_learning8_graph 80 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --cuda-graph --json-out "$out/bench_learning8_graph.json"
fi
if [ "$part" = 2 ] || [ "$part" = all ]; then
  run bench_nolegs 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 200 --no-startup --no-leg-collisions --json-out "$out/bench_nolegs.json"
  run bench_res01 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 200 --no-startup --resolution 0.1 --json-out "$out/bench_res01.json"
  run bench_capacity 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 200 --no-startup --nconmax 12 --njmax 64 --json-out "$out/bench_capacity.json"
  run gpu_tests 150 python -m pytest -q -x -p no:cacheprovider gpu_tests
fi
if [ "$part" = 9 ]; then  # the graph replay once rsl-rl's unused action sample is gone, ~5 minutes cold
  run gpu_tests9 90 python -m pytest -q -p no:cacheprovider gpu_tests/test_ppo_cuda.py gpu_tests/test_capture_gim.py
  run bench_learning9 150 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --json-out "$out/bench_learning9.json"
  run bench_learning9_graph 80 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --cuda-graph --json-out "$out/bench_learning9_graph.json"
  run bench_learning9_rslrl 60 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco --no-device-lr --json-out "$out/bench_learning9_rslrl.json"
  # issue 4's rows part 8 lacked (16384; the kernel table its 90 s cut), last: it may run out of time
  run bench_gim9 150 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml --num-envs 16384 65536
fi
if [ "$part" = 11 ]; then  # the guard's cost (queued search), graph tests, Table IV; one call of under 10 minutes cold
  run bench11 180 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 100 --no-startup --json-out "$out/bench11.json"
  run bench11_noguard 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 100 --no-startup --no-hfield-guard --json-out "$out/bench11_noguard.json"
  run bench11_project 70 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 100 --no-startup --project-hfield-collision --json-out "$out/bench11_project.json"
  run gpu_tests11 80 python -m pytest -q -p no:cacheprovider gpu_tests/test_ppo_cuda.py gpu_tests/test_capture_gim.py
  run bench_learning11_graph 90 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --cuda-graph --json-out "$out/bench_learning11_graph.json"
  run bench_learning11_tf32 60 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --variants gimloco himloco ppo --cuda-graph --tf32 --json-out "$out/bench_learning11_tf32.json"
fi
if [ "$part" = 12 ]; then  # issue 4's table with the ring prefetch beside the default, then issue 5's cold start-up
  run bench_gim12 220 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml --num-envs 4096 16384 65536
  run startup12 200 python -m gimwarp.bench --device cuda --num-envs 256 --steps 5 --json-out "$out/startup12.json"
fi
if [ "$part" = 10 ]; then  # the heightfield guard's cost (b6f434b) and the env table on its code, ~5 minutes cold
  run bench10 200 python -m gimwarp.bench --device cuda --num-envs 4096 16384 --steps 150 --no-startup --json-out "$out/bench10.json"
  run bench10_noguard 100 python -m gimwarp.bench --device cuda --num-envs 4096 16384 --steps 150 --no-startup --no-hfield-guard --json-out "$out/bench10_noguard.json"
  run profile10 90 python -m gimwarp.profile --device cuda --num-envs 4096 --steps 20 --json-out "$out/profile10.json"
fi
