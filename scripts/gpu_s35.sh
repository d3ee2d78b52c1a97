#!/usr/bin/env bash
# Session 35's device script (carry `.whl`): first, within PCF_S seconds (0: not), pcf_fused's
# layouts PCF_LAYOUTS (`gpu_targets.py --parts pcf --pcf-layouts`: each against the gather method,
# its kernel times, then the targets' PCF rows with the fastest); then scripts/normals_variants.py as gpu_s34b.sh runs it
# (hdao_sources' register caps and the factors computed late, with normals, each checked against
# the shift engine, then alternated) within CAPS_S seconds; then, within LATE_TESTS_S (0: not),
# the GPU tests matching LATE_TESTS_K run with HDAO_FACTORS = "late" (LATE=1, the default) and
# PCF_SHARED = $SHARED (if set) made the defaults in this copy of the tree only (the device's
# copy; nothing comes back).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
if [ "${PCF_S:-0}" -gt 1 ]; then
  timeout ${PCF_S} python3 scripts/gpu_targets.py --parts pcf \
    --pcf-layouts ${PCF_LAYOUTS:-128:16:4,128:16:4:0:0:1:8:2048:72,128:16:4:0:0:1:8:2048:64,128:16:4:0:0:1:8:1024:40,128:16:4,128:16:4:0:0:1:8:2048:72} \
    --json "$OUT/pcf.json" > "$OUT/pcf.txt" 2>&1
  cut -c1-400 "$OUT/pcf.txt" | tail -14
  date -u | tee -a "$OUT/gpu.txt"
fi
if [ "${CAPS_S:-300}" -gt 1 ]; then
  timeout ${CAPS_S:-300} python3 scripts/normals_variants.py --caps ${CAPS:-0,48,40,32} --late --rounds ${ROUNDS:-2} \
    > "$OUT/caps.txt" 2>&1
  grep -v '^{"device' "$OUT/caps.txt" | cut -c1-300 | tail -20
  date -u | tee -a "$OUT/gpu.txt"
fi
if [ "${LATE_TESTS_S:-0}" -gt 1 ]; then
  [ "${LATE:-1}" = 1 ] && sed -i 's/^HDAO_FACTORS: bool | str = True$/HDAO_FACTORS: bool | str = "late"/' torch_hdao/triton_kernels.py
  [ -n "${SHARED:-}" ] && sed -i "s/^PCF_SHARED = 0$/PCF_SHARED = $SHARED/" torch_hdao/triton_kernels.py
  grep -n '^HDAO_FACTORS\|^PCF_SHARED' torch_hdao/triton_kernels.py | tee -a "$OUT/gpu.txt"
  run_gpu_tests "$LATE_TESTS_S" "${LATE_TESTS_K:-triton_equals_shift}"
  date -u | tee -a "$OUT/gpu.txt"
fi
