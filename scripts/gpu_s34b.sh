#!/usr/bin/env bash
# Session 34's second device script (carry `.whl`), for the next session: with normals,
# hdao_sources' register caps (HDAO_SOURCES_MAXNREG) and the factors computed late in hdao_rows
# (HDAO_FACTORS = "late"), in scripts/normals_variants.py (each variant equal to the shift engine
# first, then alternated timings in one process), within CAPS_S seconds.
set -u
. "$(dirname "$0")/gpu_env.sh"
nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"
date -u | tee -a "$OUT/gpu.txt"
timeout ${CAPS_S:-300} python3 scripts/normals_variants.py --caps ${CAPS:-0,48,40,32} --late --rounds ${ROUNDS:-2} \
  > "$OUT/caps.txt" 2>&1
grep -v '^{"device' "$OUT/caps.txt" | cut -c1-300 | tail -20
date -u | tee -a "$OUT/gpu.txt"
