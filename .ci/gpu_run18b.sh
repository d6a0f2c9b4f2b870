#!/usr/bin/env bash
# One GPU call: the truncated exact ESDF variants (first_axis sweep / capped scan x
# _scan_pass / _window_pass) on the local maps and the global maps, then the local-fleet
# "full" update split with each variant (ExactEsdf's defaults patched) and the wavefront.
export PYTHONPATH=/root/site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt"; cat "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -n 8 --dist loadfile -rfE -k cuda \
  tests/test_kernels_esdf.py tests/test_kernels_localmap.py > "$OUT/pytest_cuda.txt" 2>&1
grep -E "^(FAILED|ERROR)|passed|failed" "$OUT/pytest_cuda.txt" | tail -8
timeout 200 python3 .ci/gpu_esdf_fleet.py cuda:0 1024 2>&1 | tee "$OUT/esdf_ab.txt"
for v in scan:32:4:8 window:32:4:8 window:32:8:8; do
  IFS=: read -r fa w qb qz <<< "$v"
  timeout 60 python3 - "$fa" "$w" "$qb" "$qz" > "$OUT/split_full_${fa}_${w}_${qb}_${qz}.txt" 2>&1 <<'PY'
import runpy, sys
import rapid_kernels.esdf as e
kw = e.ExactEsdf.__init__.__kwdefaults__
kw["first_axis"], kw["window"], kw["window_qb"], kw["window_qb_z"] = sys.argv[1], *map(int, sys.argv[2:5])
sys.argv = ["kernel_split.py", "cuda:0", "local-fleet", "full:64x64:1024"]
runpy.run_path(".ci/kernel_split.py", run_name="__main__")
PY
  echo "== full $v"; head -7 "$OUT/split_full_${fa}_${w}_${qb}_${qz}.txt"
done
timeout 60 python3 .ci/kernel_split.py cuda:0 local-fleet wavefront:64x64:1024 > "$OUT/split_wavefront.txt" 2>&1
echo "== wavefront"; head -4 "$OUT/split_wavefront.txt"
