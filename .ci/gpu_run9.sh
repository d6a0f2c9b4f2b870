#!/usr/bin/env bash
# The short form of gpu_run8.sh (~240 s, CALL_S) for a session with little device time left:
# SGM against the previous kernels (abold/), the camera split at 1024 drones, the compact-form
# block L-BFGS at 1024 drones, the SGM and local-optimiser CUDA tests.
# abold/ (ignored): the kernels to compare against, made here first with
#   mkdir -p abold && git archive 015a960 rapid_kernels | tar x -C abold   (015a960: before the packed SGM step)
# and carried to the device (carry: ["abold"]); without it the old-* configs are skipped.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 90 python3 .ci/gpu_sgm.py cuda:0 ab > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 30 python3 .ci/gpu_local.py cuda:0 1024 block > "$OUT/local_ab.txt" 2>&1; cat "$OUT/local_ab.txt"
timeout 40 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:1024 > "$OUT/camera_split.txt" 2>&1
head -24 "$OUT/camera_split.txt"
left=$((${CALL_S:-240} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_sgm.py tests/test_kernels_local_opt.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
