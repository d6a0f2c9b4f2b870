#!/usr/bin/env bash
# One GPU call: the flag pass in z-row chunks (RAPID_FLAG_ZCHUNK) against the per-voxel
# pass in the local-fleet update, its CUDA test, then a cProfile of a warm generate run.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 100 python3 -m pytest -q -p no:cacheprovider -n 4 -rfE -k "cuda and chunks" tests/test_kernels_occupancy.py \
  > "$OUT/pytest_cuda.txt" 2>&1; grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -4
for q in 0 2 4 8 0; do
  RAPID_FLAG_ZCHUNK=$q timeout 60 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 \
    --repeats 20 > "$OUT/fleet_q$q.txt" 2>&1; echo "== zchunk $q: $(tail -n 1 "$OUT/fleet_q$q.txt")"
done
timeout 200 python3 .ci/gpu_profile_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/profile.txt" 2>&1
grep -E "warm run" "$OUT/profile.txt"; grep -A32 "Ordered by: internal" "$OUT/profile.txt" | head -36
