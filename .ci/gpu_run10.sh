#!/usr/bin/env bash
# The shortest GPU call (~120 s, CALL_S): SGM at 64 VGA pairs against the previous kernels
# (abold/), then the SGM CUDA tests in what time is left.
# abold/ (ignored): the kernels to compare against, made here first with
#   mkdir -p abold && git archive 015a960 rapid_kernels | tar x -C abold   (015a960: before the packed SGM step)
# and carried to the device (carry: ["abold"]); without it the old-* configs are skipped.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 75 python3 .ci/gpu_sgm.py cuda:0 ab64 > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
left=$((${CALL_S:-120} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_sgm.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
