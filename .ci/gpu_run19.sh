#!/usr/bin/env bash
# One GPU call: CUDA tests of the ESDF and local maps, the compact ESDF A/B, the
# local-fleet kernel split at the new default.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_localmap.py tests/test_fleet_maps.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
timeout 240 python3 .ci/gpu_esdf_fleet2.py cuda:0 1024 > "$OUT/esdf_ab.txt" 2>&1; cat "$OUT/esdf_ab.txt" | grep -v Warning
timeout 100 python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 > "$OUT/split.txt" 2>&1; head -20 "$OUT/split.txt"
