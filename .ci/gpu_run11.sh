#!/usr/bin/env bash
# One GPU call (~200 s, CALL_S): SGM at 64 VGA pairs against the kernels before the packed step
# (abold/), the local maps of 1024 drones against the tree before the ring-buffer maps (abmap/),
# then the CUDA tests of the changed kernels in what time is left.
# abold/ and abmap/ (ignored) are made here first with
#   mkdir -p abold && git archive 015a960 rapid_kernels | tar x -C abold
#   mkdir -p abmap && git archive ab7312e rapid_kernels rapid_app .ci | tar x -C abmap
# and carried to the device (carry: ["abold", "abmap"]).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 75 python3 .ci/gpu_sgm.py cuda:0 ab64 > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
timeout 45 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 > "$OUT/local_fleet_new.txt" 2>&1
cat "$OUT/local_fleet_new.txt"
if [ -d abmap ]; then
  (cd abmap && PYTHONPATH=/root/site:$PWD timeout 45 python3 .ci/kernel_split.py cuda:0 local-fleet \
    wavefront:64x64:1024 > "$OUT/local_fleet_old.txt" 2>&1); cat "$OUT/local_fleet_old.txt"
fi
left=$((${CALL_S:-200} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_indexing.py tests/test_kernels_wavefront.py tests/test_kernels_localmap.py \
  tests/test_kernels_occupancy.py tests/test_kernels_sgm.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -20
