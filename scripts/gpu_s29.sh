#!/usr/bin/env bash
# Session 29's first device call (carry `.whl`): what the next kernel changes need, then the GPU
# tests. Nsight Compute on hdao_sources with normals (the normals call's largest kernel, never
# profiled) and on pcf_fused (70.7 us against a ~25 us floor); the PCF layouts' A/B; the torch
# engines' skipping on CUDA (b99d65d, untimed); then the GPU tests (SIGINT at TESTS_S).
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
sections="--section SpeedOfLight --section ComputeWorkloadAnalysis --section InstructionStats --section SchedulerStats
  --section WarpStateStats --section Occupancy --section LaunchStats --section MemoryWorkloadAnalysis_Tables"
keep="Duration|Throughput|Registers|Achieved|Stall|Block Size|Grid Size|spill|Executed Ipc|Issue Slots|Eligible|Issued Warp|Waves|Instructions|L1/TEX Hit|L2 Hit|Mem Busy|Max Bandwidth|Active Warps"
timeout ${NCU_S:-90} ncu --kernel-name regex:hdao_sources --launch-skip 2 --launch-count 1 $sections \
  python3 scripts/ncu_call.py normals --skip > "$OUT/ncu_sources_normals.txt" 2>&1
grep -E "$keep" "$OUT/ncu_sources_normals.txt" | head -40
timeout ${NCU_S:-90} ncu --kernel-name regex:pcf_fused --launch-skip 2 --launch-count 1 $sections \
  python3 scripts/ncu_call.py pcf --skip > "$OUT/ncu_pcf.txt" 2>&1
grep -E "$keep" "$OUT/ncu_pcf.txt" | head -40
date -u | tee -a "$OUT/gpu.txt"
timeout ${LAYOUTS_S:-150} python3 scripts/gpu_targets.py --parts pcf \
  --pcf-layouts 128:0:4:0,128:0:4:4,128:8:4:0,128:16:4:0,128:32:4:0,256:16:8:0,128:8:4:4,64:8:2:0 \
  --json "$OUT/targets_pcf.json" > "$OUT/targets_pcf.txt" 2>&1
grep -v "^{\"device" "$OUT/targets_pcf.txt" | cut -c1-300 | tail -16
timeout ${TORCH_S:-60} python3 scripts/skip_ratio.py --device cuda --engine shift --scenes scene,s3,noise,sph --calls 7 \
  > "$OUT/torch_skip.txt" 2>&1; cat "$OUT/torch_skip.txt" | tail -6
date -u | tee -a "$OUT/gpu.txt"
timeout -s INT ${TESTS_S:-200} python3 -m pytest -v -n ${WORKERS:-14} -m gpu tests/test_gpu.py -p no:cacheprovider \
  --durations=0 > "$OUT/gpu_tests.txt" 2>&1
tail -3 "$OUT/gpu_tests.txt"
grep -oE "(PASSED|FAILED|ERROR|SKIPPED) +tests/test_gpu.py::[^ ]+|tests/test_gpu.py::[^ ]+ (PASSED|FAILED|ERROR|SKIPPED)" \
  "$OUT/gpu_tests.txt" | sort | head -40
