#!/usr/bin/env bash
# One GPU call: the block L-BFGS with the age-ordered history against abold/ (the kernels
# before it, carried: `git archive <rev> rapid_kernels | tar x -C abold`), CUDA tests first.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_local_opt.py tests/test_planning_local.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
for round in 1 2; do
  for side in new old; do
    pp=/root/site:$PWD; [ "$side" = old ] && pp=/root/site:$PWD/abold:$PWD
    PYTHONPATH=$pp timeout 90 python3 .ci/gpu_local.py cuda:0 1024 block > "$OUT/local_${side}_${round}.txt" 2>&1
    echo "== local replan $side round $round"; tail -n 1 "$OUT/local_${side}_${round}.txt"
  done
done
