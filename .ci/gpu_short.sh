#!/usr/bin/env bash
# The short GPU call when little device time is left: the SGM A/B (thread-a-line vs
# split lanes), then the CUDA tests of the kernels changed since the last full CUDA run.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 170 python3 .ci/gpu_sgm.py cuda:0 planar-otf > "$OUT/sgm_ab.txt" 2>&1; cat "$OUT/sgm_ab.txt"
left=$((${CALL_S:-560} - SECONDS)); echo "tests get ${left} s"
timeout "$left" python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_kernels_sgm.py tests/test_kernels_depth.py \
  tests/test_planning_actions.py tests/test_kernels_esdf.py tests/test_kernels_wavefront.py tests/test_kernels_localmap.py \
  tests/test_sensors_camera.py tests/test_planning_bspline_opt.py > "$OUT/pytest_cuda.txt" 2>&1
tail -n 12 "$OUT/pytest_cuda.txt"
