#!/usr/bin/env bash
# One short GPU call (CALL_S, default 240 s) for a session with little device time left:
# correctness first, the CUDA tests of every kernel changed since run 5 (none has run on a
# GPU since), then the ring-buffer local maps and the preconditioned local replan at 1024
# drones in what is left.
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-240}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout $((CALL_S - 70)) python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_sgm.py tests/test_kernels_local_opt.py tests/test_planning_local.py \
  tests/test_kernels_indexing.py tests/test_kernels_wavefront.py tests/test_kernels_localmap.py \
  tests/test_kernels_occupancy.py tests/test_kernels_query.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
left=$((CALL_S - SECONDS)); echo "timings get ${left} s"
[ "$left" -gt 40 ] && timeout $((left / 2)) python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 \
  > "$OUT/local_fleet_new.txt" 2>&1; cat "$OUT/local_fleet_new.txt" 2>/dev/null | tail -20
left=$((CALL_S - SECONDS))
[ "$left" -gt 20 ] && timeout $((left - 5)) python3 .ci/gpu_local.py cuda:0 1024 block > "$OUT/local_replan.txt" 2>&1
cat "$OUT/local_replan.txt" 2>/dev/null | tail -20
