#!/usr/bin/env bash
# One GPU call (twentieth session): ncu of the local-fleet update's kernels, the SGM cost
# A/B (census / ad_census), the 1024-drone generate bench after and before (abold/).
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 /usr/local/cuda/bin/ncu --kernel-name-base function -k regex:"esdf_|occ_|_cast|_bev" -c 8 \
  --section SpeedOfLight --section Occupancy --section LaunchStats --section WarpStateStats --section MemoryWorkloadAnalysis \
  python3 -m rapid_app.cli bench local-fleet --size full:64x64:1024 --device cuda:0 --repeats 1 --warmup 0 \
  > "$OUT/ncu.txt" 2>&1; grep -E "esdf_|occ_|_cast|_bev|Duration|Throughput|Registers|Achieved Occupancy|Theoretical Occupancy|Stall|ERR|Warp Cycles" "$OUT/ncu.txt" | head -120
timeout 120 python3 -m rapid_app.cli bench sgm --size 640x480:64 --size 640x480:64:ad_census --device cuda:0 \
  > "$OUT/sgm.txt" 2>&1; tail -n 4 "$OUT/sgm.txt"
timeout 170 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 --device cuda:0 --repeats 2 --warmup 1 \
  > "$OUT/generate_new.txt" 2>&1; echo "== generate new"; tail -n 3 "$OUT/generate_new.txt"
(cd abold && PYTHONPATH=/root/site:$PWD timeout 150 python3 -m rapid_app.cli bench generate --size sgm:640x480:1024:4 \
  --device cuda:0 --repeats 2 --warmup 1 > "$OUT/generate_old.txt" 2>&1); echo "== generate old"; tail -n 3 "$OUT/generate_old.txt"
