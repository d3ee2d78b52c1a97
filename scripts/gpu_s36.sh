#!/usr/bin/env bash
# Session 36's first device call (carry `.whl`): v19, PCF's interior footprints as tld4 gathers
# through a texture object (PCF_TEXTURE, off by default). First its GPU test (the gathers equal
# the loads bit for bit, special values, batches, a map no texture object can describe), then
# pcf_fused's layouts with and without the gathers, alternated (gpu_targets.py --pcf-layouts: each
# row's error against the gather method and whether it equals the first layout, the loads, bit
# for bit), then Nsight Compute on the gathers' pcf_fused. Limits: TESTS_S, PCF_S, NCU_S.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, triton; print('torch', torch.__version__, 'triton', triton.__version__)" | tee -a "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
WORKERS=4 run_gpu_tests ${TESTS_S:-150} "texture_gathers"
date -u | tee -a "$OUT/gpu.txt"
timeout ${PCF_S:-240} python3 scripts/gpu_targets.py --parts pcf --json "$OUT/pcf.json" \
  --pcf-layouts ${LAYOUTS:-128:16:4:0:0:1:8:0,128:16:4:0:0:1:8:1,128:8:4:0:0:1:8:1,256:16:8:0:0:1:8:1,128:16:4:0:0:1:8:0,128:16:4:0:0:1:8:1} \
  > "$OUT/pcf.txt" 2>&1
grep -v "^{\"device" "$OUT/pcf.txt" | cut -c1-420 | tail -30
date -u | tee -a "$OUT/gpu.txt"
timeout ${NCU_S:-90} ncu --kernel-name "regex:pcf_fused" --launch-skip 2 --launch-count 1 --section SpeedOfLight \
  --section ComputeWorkloadAnalysis --section InstructionStats --section SchedulerStats --section WarpStateStats \
  --section Occupancy --section LaunchStats --section MemoryWorkloadAnalysis_Tables \
  python3 scripts/ncu_call.py pcf --skip --pcf-texture > "$OUT/ncu_pcf_texture.txt" 2>&1
grep -E "Duration|Throughput|Registers|Achieved|Stall|Block Size|Grid Size|Executed Ipc|Issue Slots|Eligible|Issued Warp|Waves|Instructions|L1/TEX Hit|L2 Hit|Mem Busy|Active Warps|Busy" \
  "$OUT/ncu_pcf_texture.txt" | tail -30
date -u | tee -a "$OUT/gpu.txt"
