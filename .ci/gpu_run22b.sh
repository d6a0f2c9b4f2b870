#!/usr/bin/env bash
# Twenty-first session, GPU part B: the CUDA tests of the side stream, SGM, depth/noise,
# ESDF and occupancy kernels; the camera stage's kernel split, new and old; on an 80 GB card the Newton leak check (two 1024-drone runs).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"
timeout ${TEST_S:-330} python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_sidestream.py tests/test_kernels_sgm.py tests/test_kernels_depth.py tests/test_kernels_esdf.py \
  tests/test_kernels_occupancy.py ${EXTRA_TESTS:-} > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
# the camera stage's kernels (median-of-9 networks, blur weights, padded transpose tile)
# against the session's start (abold/ = 41d8fd5)
timeout 100 python3 .ci/kernel_split.py cuda:0 camera sgm:640x480:256 > "$OUT/split_new.txt" 2>&1; grep -v Warn "$OUT/split_new.txt" | head -22
if [ -d abold ]; then
  (cd abold && PYTHONPATH=/root/site:$PWD timeout 100 python3 ../.ci/kernel_split.py cuda:0 camera sgm:640x480:256 \
    > "$OUT/split_old.txt" 2>&1); grep -v Warn "$OUT/split_old.txt" | head -22
fi
if grep -q H100 "$OUT/gpu.txt"; then
  timeout 200 python3 .ci/gpu_twice_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/twice.txt" 2>&1; tail -n 4 "$OUT/twice.txt"
fi
