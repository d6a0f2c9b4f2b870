#!/usr/bin/env bash
# One GPU call (~200 s, CALL_S): the local maps of 1024 drones (ring buffers), SGM at 64 VGA
# pairs against the kernels before the packed step (abold/), the CUDA tests of the changed
# kernels, then, in what time is left, the local maps of the tree before the ring buffers (abmap/).
# abold/ and abmap/ (ignored) are made here first with
#   mkdir -p abold && git archive 015a960 rapid_kernels | tar x -C abold
#   mkdir -p abmap && git archive ab7312e rapid_kernels rapid_app .ci | tar x -C abmap
# and carried to the device (carry: ["abold", "abmap"]).
export PYTHONPATH=/root/site:$PWD
CALL_S=${CALL_S:-200}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 45 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 > "$OUT/local_fleet_new.txt" 2>&1
cat "$OUT/local_fleet_new.txt"
timeout 70 python3 .ci/gpu_sgm.py cuda:0 ab64 > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
left=$((CALL_S - SECONDS - 30)); [ "$left" -lt 40 ] && left=40; echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_indexing.py tests/test_kernels_wavefront.py tests/test_kernels_localmap.py \
  tests/test_kernels_occupancy.py tests/test_kernels_query.py tests/test_kernels_sgm.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
left=$((CALL_S - SECONDS)); echo "old local maps get ${left} s"
if [ -d abmap ] && [ "$left" -gt 20 ]; then
  (cd abmap && PYTHONPATH=/root/site:$PWD timeout "$left" python3 .ci/kernel_split.py cuda:0 local-fleet \
    wavefront:64x64:1024 > "$OUT/local_fleet_old.txt" 2>&1); cat "$OUT/local_fleet_old.txt"
fi
