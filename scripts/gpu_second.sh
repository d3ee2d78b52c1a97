#!/usr/bin/env bash
# The second device call of a session, in order of need: the PCF layouts (raster order and tiles,
# with and without PCF_INSIDE; the vector loads it was to time were taken out in session 40); what
# the normals pass waits on (Nsight Compute: instructions executed, issue and warp states, beside
# the depth-only pass, and the same for pcf_fused); the factors A/B with normals; the skip sweep
# on the exact apron. Carry `.whl`. Logs come back in $OUT.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"; date -u | tee -a "$OUT/gpu.txt"
timeout 170 python3 scripts/gpu_targets.py --parts pcf \
  --pcf-layouts 128:0:4,128:0:4:0:0,128:8:4,256:16:8 \
  --json "$OUT/targets_pcf.json" > "$OUT/targets_pcf.txt" 2>&1; tail -20 "$OUT/targets_pcf.txt"
metrics="sm__inst_executed.sum,smsp__cycles_active.avg,sm__warps_active.avg.pct_of_peak_sustained_active,\
smsp__issue_active.avg.pct_of_peak_sustained_active,\
l1tex__t_requests_pipe_lsu_mem_global_op_ld.sum,l1tex__t_sectors_pipe_lsu_mem_global_op_ld.sum,gpu__time_duration.sum"
for what in depth normals; do
  timeout 60 ncu --kernel-name regex:hdao_rows --launch-skip 2 --launch-count 1 --metrics "$metrics" \
    --section WarpStateStats --section Occupancy python3 scripts/ncu_call.py $what > "$OUT/ncu_$what.txt" 2>&1
  grep -E "inst_executed|cycles_active|warps_active|issue_active|duration|Registers|Achieved|Stall|requests|sectors" \
    "$OUT/ncu_$what.txt" | head -24
done
timeout 60 ncu --kernel-name regex:pcf_fused --launch-skip 2 --launch-count 1 --metrics "$metrics" \
  --section WarpStateStats --section MemoryWorkloadAnalysis_Tables --section Occupancy \
  python3 scripts/ncu_call.py pcf --skip > "$OUT/ncu_pcf.txt" 2>&1
grep -E "inst_executed|wavefronts|requests|sectors|duration|Registers|Achieved|issue_active" "$OUT/ncu_pcf.txt" | head -20
for flag in "" --no-factors; do
  timeout 80 python3 scripts/gpu_probe.py --rings 4 --normals --variants rows:8:80 $flag > "$OUT/probe_normals$flag.txt" 2>&1
  tail -5 "$OUT/probe_normals$flag.txt"
done
timeout 90 python3 scripts/gpu_targets.py --parts skip --exact-apron --json "$OUT/targets_apron.json" \
  > "$OUT/targets_apron.txt" 2>&1; tail -14 "$OUT/targets_apron.txt"
