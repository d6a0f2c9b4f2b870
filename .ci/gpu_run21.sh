#!/usr/bin/env bash
# Ready for the next GPU session (not yet run): what the twentieth session left untimed.
# ad_census stage by stage, the CUDA tests of this session's kernels, the local-fleet
# update, generate with the step-record block copy (old: abold/ holding the tree to
# compare), and on an 80 GB card the Newton leak check.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 .ci/gpu_sgm_ad.py cuda:0 64 > "$OUT/sgm_ad.txt" 2>&1; grep -v Warning "$OUT/sgm_ad.txt"
timeout 240 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_occupancy.py tests/test_kernels_sgm.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
timeout 90 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 --repeats 20 \
  > "$OUT/fleet_new.txt" 2>&1; echo "== fleet: $(tail -n 1 "$OUT/fleet_new.txt")"
timeout 170 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 --device cuda:0 --repeats 2 --warmup 1 \
  > "$OUT/generate_new.txt" 2>&1; echo "== generate new"; tail -n 2 "$OUT/generate_new.txt"
if [ -d abold ]; then
  (cd abold && PYTHONPATH=/root/site:$PWD timeout 150 python3 -m rapid_app.cli bench generate \
    --size sgm:640x480:1024:4 --device cuda:0 --repeats 2 --warmup 1 > "$OUT/generate_old.txt" 2>&1)
  echo "== generate old"; tail -n 2 "$OUT/generate_old.txt"
fi
if grep -q H100 "$OUT/gpu.txt"; then
  timeout 200 python3 .ci/gpu_twice_generate.py cuda:0 sgm:640x480:1024:4 > "$OUT/twice.txt" 2>&1; tail -n 8 "$OUT/twice.txt"
fi
