#!/usr/bin/env bash
# Session 35's device script (carry `.whl`): scripts/normals_variants.py as gpu_s34b.sh runs it
# (hdao_sources' register caps and the factors computed late, with normals, each checked against
# the shift engine, then alternated) within CAPS_S seconds; then, within LATE_TESTS_S (0: not),
# the GPU tests matching LATE_TESTS_K run with HDAO_FACTORS = "late" made the default in this
# copy of the tree only (the device's copy; nothing comes back).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
if [ "${CAPS_S:-300}" -gt 1 ]; then
  timeout ${CAPS_S:-300} python3 scripts/normals_variants.py --caps ${CAPS:-0,48,40,32} --late --rounds ${ROUNDS:-2} \
    > "$OUT/caps.txt" 2>&1
  grep -v '^{"device' "$OUT/caps.txt" | cut -c1-300 | tail -20
  date -u | tee -a "$OUT/gpu.txt"
fi
if [ "${LATE_TESTS_S:-0}" -gt 1 ]; then
  sed -i 's/^HDAO_FACTORS: bool | str = True$/HDAO_FACTORS: bool | str = "late"/' torch_hdao/triton_kernels.py
  grep -n '^HDAO_FACTORS' torch_hdao/triton_kernels.py | tee -a "$OUT/gpu.txt"
  run_gpu_tests "$LATE_TESTS_S" "${LATE_TESTS_K:-triton_equals_shift}"
  date -u | tee -a "$OUT/gpu.txt"
fi
