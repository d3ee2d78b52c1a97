#!/usr/bin/env bash
# The first device call of a session (TRITON_NOTES "The next device calls"): the GPU tests (WORKERS
# processes, SIGINT at TESTS_S), the targets (PARTS of gpu_targets.py, default with both precisions
# in the same run), then the add-max A/B depth only (PROBES=0: not).
# Carry `.whl` (kornia). Logs come back in $OUT.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout -s INT ${TESTS_S:-200} python3 -m pytest -v -n ${WORKERS:-12} -m gpu tests/test_gpu.py -p no:cacheprovider --durations=0 \
  > "$OUT/gpu_tests.txt" 2>&1
tail -4 "$OUT/gpu_tests.txt"
grep -E "FAILED|ERROR" "$OUT/gpu_tests.txt" | head -20
timeout ${TARGETS_S:-150} python3 scripts/gpu_targets.py --parts ${PARTS:-hdao,reduced,pcf} --json "$OUT/targets.json" \
  > "$OUT/targets.txt" 2>&1
grep -v "^{\"device" "$OUT/targets.txt" | tail -40
[ "${PROBES:-1}" = 1 ] && for flag in "" --no-addmax; do
  timeout 70 python3 scripts/gpu_probe.py --rings 4 --variants rows:8:80 $flag > "$OUT/probe_depth$flag.txt" 2>&1
  tail -6 "$OUT/probe_depth$flag.txt"
done
