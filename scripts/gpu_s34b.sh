#!/usr/bin/env bash
# Session 34's second device script (carry `.whl`): hdao_sources' register cap with normals
# (HDAO_SOURCES_MAXNREG; scripts/sources_maxnreg.py: each cap equal to the shift engine first,
# then alternated timings in one process), within CAPS_S seconds.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${CAPS_S:-200} python3 scripts/sources_maxnreg.py --caps ${CAPS:-0,48,40,32} --rounds ${ROUNDS:-2} \
  > "$OUT/caps.txt" 2>&1
grep -v '^{"device' "$OUT/caps.txt" | cut -c1-300 | tail -20
date -u | tee -a "$OUT/gpu.txt"
