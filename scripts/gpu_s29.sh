#!/usr/bin/env bash
# Session 29's device call (carry `.whl` and `.ab`, the old tree: scripts/tree_ab.py), in order of
# need: the A/B of this tree's kernels against the old tree's (v13: hdao_sources carries the row
# below, hdao_rows' skipped tiles write 1 without the epilogue); the GPU tests (SIGINT at
# TESTS_S); Nsight Compute on hdao_sources with normals (the normals call's largest kernel,
# never profiled); the torch engines' skipping on CUDA (b99d65d,
# untimed); the PCF layouts' A/B; Nsight Compute on pcf_fused (70.7 us against a ~25 us floor).
# Each part's limit is an environment variable (AB_S, TESTS_S, NCU_S, TORCH_S, LAYOUTS_S; the
# last 0: no PCF parts; the others at least 1, since `timeout 0` sets no limit).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${AB_S:-110} python3 scripts/tree_ab.py --old .ab > "$OUT/tree_ab.txt" 2>&1
grep -v '^{"device' "$OUT/tree_ab.txt" | cut -c1-330 | tail -30
date -u | tee -a "$OUT/gpu.txt"
timeout -s INT ${TESTS_S:-180} python3 -m pytest -v -n ${WORKERS:-14} -m gpu tests/test_gpu.py -p no:cacheprovider \
  --durations=0 > "$OUT/gpu_tests.txt" 2>&1
gpu_test_results "$OUT/gpu_tests.txt"
date -u | tee -a "$OUT/gpu.txt"
ncu_profile hdao_sources normals ${NCU_S:-70} "$OUT/ncu_sources_normals.txt"
timeout ${TORCH_S:-45} python3 scripts/skip_ratio.py --device cuda --engine shift --scenes scene,s3,noise --calls 5 \
  > "$OUT/torch_skip.txt" 2>&1; tail -4 "$OUT/torch_skip.txt"
date -u | tee -a "$OUT/gpu.txt"
[ "${LAYOUTS_S:-100}" -gt 0 ] || exit 0  # LAYOUTS_S=0: stop before the PCF parts
timeout ${LAYOUTS_S:-100} python3 scripts/gpu_targets.py --parts pcf \
  --pcf-layouts 128:0:4,128:8:4,128:16:4,256:16:8,64:8:2 \
  --json "$OUT/targets_pcf.json" > "$OUT/targets_pcf.txt" 2>&1
grep -v "^{\"device" "$OUT/targets_pcf.txt" | cut -c1-300 | tail -12
ncu_profile pcf_fused pcf ${NCU_S:-70} "$OUT/ncu_sources_normals.txt"
