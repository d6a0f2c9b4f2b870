#!/usr/bin/env bash
# One GPU call (CALL_S, default 420 s): the CUDA tests of the preconditioned local L-BFGS,
# the local replan A/B (preconditioned default against plain L-BFGS at 200 iterations, block
# a drone, 1024 and 4096 drones), then .ci/gpu_run11.sh (ring-buffer local maps, packed SGM
# A/B, the CUDA tests of the kernels changed since run 5) and, in what is left, the
# end-to-end generate of 1024 VGA-SGM drones (as .ci/gpu_run12.sh).
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-420}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -n 4 --dist loadfile -rfE -k cuda \
  tests/test_kernels_local_opt.py tests/test_planning_local.py > "$OUT/pytest_cuda_local.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda_local.txt" | tail -20
timeout 90 python3 .ci/gpu_local.py cuda:0 1024 4096 block plain > "$OUT/local_replan.txt" 2>&1
cat "$OUT/local_replan.txt"
left=$((CALL_S - SECONDS)); echo "run11 + generate get ${left} s"
if [ "$left" -gt 150 ]; then
  CALL_S=$((left + 130)) bash .ci/gpu_run12.sh
elif [ "$left" -gt 60 ]; then
  CALL_S=$left bash .ci/gpu_run11.sh
fi
