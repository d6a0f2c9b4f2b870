#!/usr/bin/env bash
# One GPU call (twentieth session, second machine): local-fleet before (abold/, ff30883)
# and after, the packed window-pass A/B, the kernel split, ncu of the packed passes, the
# SGM cost A/B (census / integer ad_census).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 90 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 \
  --device cuda:0 --repeats 20 > "$OUT/fleet_old.txt" 2>&1); echo "== old: $(tail -n 1 "$OUT/fleet_old.txt")"
timeout 90 python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 --repeats 20 \
  > "$OUT/fleet_new.txt" 2>&1; echo "== new: $(tail -n 1 "$OUT/fleet_new.txt")"
timeout 200 python3 .ci/gpu_esdf_fleet4.py cuda:0 1024 > "$OUT/esdf_ab.txt" 2>&1; grep -v Warning "$OUT/esdf_ab.txt"
timeout 100 python3 .ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 > "$OUT/split.txt" 2>&1; head -14 "$OUT/split.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 100 python3 ../.ci/kernel_split.py cuda:0 local-fleet full:64x64:1024 \
  > "$OUT/split_old.txt" 2>&1); echo "== old split"; head -14 "$OUT/split_old.txt"
timeout 120 /usr/local/cuda/bin/ncu --kernel-name-base function -k regex:"esdf_window_pass_c|esdf_first_mask" -c 3 \
  --section SpeedOfLight --section Occupancy --section InstructionStats --section ComputeWorkloadAnalysis \
  python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 --repeats 1 --warmup 0 \
  > "$OUT/ncu.txt" 2>&1; grep -E "esdf_|Duration|Executed Instructions |Issue Slots Busy|Registers Per|Theoretical Occ|Compute \(SM\)" "$OUT/ncu.txt" | head -40
timeout 120 python3 -m rapid_app.cli bench sgm --size 640x480:64 --size 640x480:64:ad_census --device cuda:0 \
  > "$OUT/sgm.txt" 2>&1; tail -n 3 "$OUT/sgm.txt"
