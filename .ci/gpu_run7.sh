#!/usr/bin/env bash
# The short GPU call (~110 s) when a start leaves little device time: the compact-form block
# L-BFGS at 1024 drones, the CUDA tests of the kernels changed since run 5, SGM chunk sizes.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 30 python3 .ci/gpu_local.py cuda:0 1024 block > "$OUT/local_ab.txt" 2>&1; cat "$OUT/local_ab.txt"
timeout 55 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_local_opt.py tests/test_planning_local.py tests/test_kernels_esdf.py tests/test_kernels_sgm.py \
  tests/test_kernels_occupancy.py tests/test_kernels_localmap.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
timeout $((${CALL_S:-110} - SECONDS)) python3 .ci/gpu_sgm.py cuda:0 chunks > "$OUT/sgm_chunks.txt" 2>&1
grep -v split "$OUT/sgm_chunks.txt"
