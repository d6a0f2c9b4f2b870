#!/usr/bin/env bash
# One GPU call (twentieth session): the local-fleet update before (abold/, the tree of
# ff30883) and after, the skip / cast-store A/B, the kernel split, CUDA tests of the maps.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 90 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 \
  --device cuda:0 --repeats 20 > "$OUT/fleet_old.txt" 2>&1); echo "== old: $(tail -n 1 "$OUT/fleet_old.txt")"
timeout 90 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 --repeats 20 \
  > "$OUT/fleet_new.txt" 2>&1; echo "== new: $(tail -n 1 "$OUT/fleet_new.txt")"
timeout 240 python3 .ci/gpu_esdf_fleet3.py cuda:0 1024 > "$OUT/esdf_ab.txt" 2>&1; grep -v Warning "$OUT/esdf_ab.txt"
timeout 100 python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 > "$OUT/split.txt" 2>&1; head -20 "$OUT/split.txt"
timeout 200 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_occupancy.py tests/test_kernels_localmap.py tests/test_fleet_maps.py \
  > "$OUT/pytest_cuda.txt" 2>&1; grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
