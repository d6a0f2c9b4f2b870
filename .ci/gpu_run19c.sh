#!/usr/bin/env bash
# One GPU call: CUDA tests of the mapping kernels, the ESDF z-pass A/B, the local-fleet
# update before (abold/: the tree of e8cdddc, carried) and after, and its kernel split.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 170 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_localmap.py tests/test_kernels_occupancy.py \
  tests/test_fleet_maps.py tests/test_kernels_wavefront.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
timeout 200 python3 .ci/gpu_esdf_fleet2.py cuda:0 1024 > "$OUT/esdf_ab.txt" 2>&1; grep -v Warning "$OUT/esdf_ab.txt"
for side in old new old new; do
  pp=/root/site:$PWD; [ "$side" = old ] && pp=/root/site:$PWD/abold:$PWD
  PYTHONPATH=$pp timeout 100 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 \
    --repeats 20 > "$OUT/fleet_$side.txt" 2>&1; echo "== fleet $side"; tail -n 2 "$OUT/fleet_$side.txt"
done
timeout 100 python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 > "$OUT/split.txt" 2>&1; head -12 "$OUT/split.txt"
