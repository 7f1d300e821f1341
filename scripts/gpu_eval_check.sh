# The check before a 4096-trial Table I on the GPU machine (sourced by gpu_table1.sh and
# gpu_train_session.sh): gpu_tests/test_evaluate_cuda.py, once per commit and machine.
# logs/ is git-ignored, so the marker stays on the warm machine between calls; a call with other
# code (GIMWARP_COMMIT) runs the check again.
eval_marker=logs/eval_ok
eval_check_cmd=(python -m pytest -q -rA -p no:cacheprovider gpu_tests/test_evaluate_cuda.py)

# eval_check_passed REPORT: 0 if the check passed here for this commit (run now if not yet), else 1.
eval_check_passed() {
  local report=$1 commit=${GIMWARP_COMMIT:-unknown}
  [ "$(cat "$eval_marker" 2>/dev/null)" = "$commit" ] && { echo "gpu_eval: passed here for $commit"; return 0; }
  echo "== gpu_eval: ${eval_check_cmd[*]}"
  timeout "${EVAL_CHECK_SECONDS:-300}" "${eval_check_cmd[@]}" 2>&1 | grep -v '^Module' > "$report"
  tail -n 4 "$report"
  eval_check_recorded "$report"
}

# eval_check_recorded REPORT: 0 and the marker written if REPORT lists both tests as passed.
eval_check_recorded() {
  local report=$1
  grep -q "^PASSED gpu_tests/test_evaluate_cuda.py::test_cuda_cells_match_the_cpu_ones" "$report" &&
    grep -q "^PASSED gpu_tests/test_evaluate_cuda.py::test_an_env_per_cell_does_not_pile_up" "$report" || return 1
  mkdir -p "$(dirname "$eval_marker")" && echo "${GIMWARP_COMMIT:-unknown}" > "$eval_marker"
}
