#!/usr/bin/env bash
# Session 31's first device call (carry `.whl`): pcf_window (PCF_RECEIVERS: receivers a lane that
# read one window) against pcf_fused's default tiles in one process, 8x8 Gaussian at 1920x1080
# (gpu_targets.py --pcf-layouts, the default first and last: the run's noise), then the PCF GPU
# tests, which now hold the window layouts (bit for bit pcf_fused's tiles). Limits: PCF_S, TESTS_S.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${PCF_S:-300} python3 scripts/gpu_targets.py --parts pcf --json "$OUT/pcf.json" \
  --pcf-layouts ${LAYOUTS:-128:16:4,128:8:4:0:0:1:8:2:1,128:16:4:0:0:1:8:2:1,128:4:4:0:0:1:8:4:2,256:8:8:0:0:1:8:2:1,128:16:4} \
  > "$OUT/pcf.txt" 2>&1
grep -v "^{\"device" "$OUT/pcf.txt" | cut -c1-400 | tail -30
date -u | tee -a "$OUT/gpu.txt"
timeout -s INT ${TESTS_S:-200} python3 -m pytest -v -n ${WORKERS:-14} -m gpu tests/test_gpu.py -p no:cacheprovider \
  -k "pcf_triton_matches_reference or pcf_receivers_a_lane" --durations=0 > "$OUT/gpu_tests.txt" 2>&1
gpu_test_results "$OUT/gpu_tests.txt"
grep -E "^E |Error|assert" "$OUT/gpu_tests.txt" | head -20
date -u | tee -a "$OUT/gpu.txt"
