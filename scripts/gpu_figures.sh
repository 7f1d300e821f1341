#!/usr/bin/env bash
# The GPU figures NOTES.md reports, in one go (each command bounded so the whole fits ~9 minutes).
# Usage on a CUDA machine: bash scripts/gpu_figures.sh OUT_DIR
set -u
out=${1:-gpu_figures}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/card.txt"
git rev-parse HEAD 2>/dev/null | tee "$out/commit.txt"
run() { local name=$1 limit=$2; shift 2; echo "== $name: $*"; timeout "$limit" "$@" 2>&1 | grep -v '^Module' > "$out/$name.log"; tail -n 14 "$out/$name.log"; }
run bench_env 200 python -m gimwarp.bench --device cuda --num-envs 4096 8192 16384 --steps 200 --no-startup --json-out "$out/bench_env.json"
run bench_gim 120 python -m kernels.bench_gim --device cuda --physics-mjcf assets/go2/go2.xml
run bench_learning 200 python -m gimwarp.bench_learning --device cuda --num-envs 4096 --iterations 2 --json-out "$out/bench_learning.json"
run bench_nolegs 60 python -m gimwarp.bench --device cuda --num-envs 4096 --steps 200 --no-startup --no-leg-collisions --json-out "$out/bench_nolegs.json"
run gpu_tests 150 python -m pytest -q -x -p no:cacheprovider gpu_tests
