#!/usr/bin/env bash
# Twenty-first session, GPU part B: the CUDA tests of the SGM, depth/noise (the register
# medians, blur weights), ESDF and occupancy kernels; on an 80 GB card the Newton leak
# check (two 1024-drone runs).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"
timeout ${TEST_S:-330} python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_pixelops.py tests/test_kernels_sgm.py tests/test_kernels_depth.py tests/test_kernels_esdf.py \
  tests/test_kernels_occupancy.py ${EXTRA_TESTS:-} > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
if grep -q H100 "$OUT/gpu.txt"; then
  timeout 200 python3 .ci/gpu_twice_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/twice.txt" 2>&1; tail -n 4 "$OUT/twice.txt"
fi
