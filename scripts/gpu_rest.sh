#!/usr/bin/env bash
# A short device call after gpu_first.sh ran out of time: the GPU tests it left (KEEP, a pytest
# -k expression; all without it; WORKERS processes), the skip sweep (Triton on the bench's
# skipping scenes, the shift engine on the scattered tiles), and Nsight Compute on hdao_sources
# with normals (NCU_S=0: none). Carry `.whl`.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"; date -u | tee -a "$OUT/gpu.txt"
timeout -s INT ${TESTS_S:-150} python3 -m pytest -v -n ${WORKERS:-4} -m gpu tests/test_gpu.py ${KEEP:+-k "$KEEP"} \
  -p no:cacheprovider --durations=0 > "$OUT/gpu_tests_rest.txt" 2>&1
tail -4 "$OUT/gpu_tests_rest.txt"
grep -oE "(PASSED|FAILED|ERROR) tests/test_gpu.py::[^ ]+|tests/test_gpu.py::[^ ]+ (PASSED|FAILED|ERROR)" "$OUT/gpu_tests_rest.txt" | sort | head -40
timeout ${SKIP_S:-150} python3 scripts/gpu_targets.py --parts skip --json "$OUT/targets_skip.json" > "$OUT/targets_skip.txt" 2>&1
grep -v "^{\"device" "$OUT/targets_skip.txt" | tail -20
[ "${NCU_S:-90}" -gt 0 ] || exit 0  # NCU_S=0: no Nsight Compute
timeout ${NCU_S:-90} ncu --kernel-name regex:hdao_sources --launch-skip 2 --launch-count 1 --section SpeedOfLight \
  --section MemoryWorkloadAnalysis_Tables --section Occupancy --section LaunchStats --section WarpStateStats \
  python3 scripts/ncu_call.py normals > "$OUT/ncu_sources_normals.txt" 2>&1
grep -E "Duration|Throughput|Registers|Achieved|Stall|Block Size|Grid Size|Local|spill|Excessive|uncoalesced" \
  "$OUT/ncu_sources_normals.txt" | head -40
