#!/usr/bin/env bash
# One GPU call (CALL_S, default 560 s) after the eighteenth session's changes: the CUDA tests
# of the local optimiser (approximate Armijo), the local replanner and the local maps
# (wavefront atomics), then A/B against abold/ (rapid_kernels of 0001111, carried:
# `git archive 0001111 rapid_kernels | tar x -C abold`): the local-map fleet split and the
# 1024-drone local replan step.
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-560}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 200 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_local_opt.py tests/test_planning_local.py tests/test_kernels_wavefront.py \
  tests/test_kernels_localmap.py tests/test_fleet_maps.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -15
for round in 1 2; do
  for side in new old; do
    left=$((CALL_S - SECONDS)); [ "$left" -lt 60 ] && break 2
    pp=/root/site:$PWD; [ "$side" = old ] && pp=/root/site:$PWD/abold:$PWD
    PYTHONPATH=$pp timeout 90 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 \
      > "$OUT/split_${side}_${round}.txt" 2>&1
    echo "== local-fleet $side round $round"; head -14 "$OUT/split_${side}_${round}.txt"
    PYTHONPATH=$pp timeout 90 python3 .ci/gpu_local.py cuda:0 1024 block > "$OUT/local_${side}_${round}.txt" 2>&1
    echo "== local replan $side round $round"; tail -2 "$OUT/local_${side}_${round}.txt"
  done
done
left=$((CALL_S - SECONDS)); echo "left ${left} s"
[ "$left" -gt 70 ] && timeout $((left - 10)) python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 \
  > "$OUT/split_full.txt" 2>&1 && head -14 "$OUT/split_full.txt"
