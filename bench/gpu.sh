#!/usr/bin/env bash
# Every GPU measurement in one device call (8 files, as many as a device call brings back): the
# machine and the CUDA tests (gpu.txt), simulator throughput (Warp CPU vs
# CUDA, and NumPy), the planning benchmark on cpu and cuda, and a sweep of plans in lockstep. Writes into $OUT (default
# bench/results). Run from the project root with warp importable and the project importable as
# `muscleplan` (on the device machine: PYTHONPATH=/root/site:/root/pkgs with
# /root/pkgs/muscleplan -> the project root).
set -u
out=${OUT:-bench/results}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$out/gpu.txt" 2>&1
python - <<'PY' >> "$out/gpu.txt" 2>&1
import os, platform, warp as wp
wp.init()
print("warp", wp.__version__, "cpus", os.cpu_count(), platform.processor())
PY
if python -c "import pytest" 2>/dev/null; then
  timeout 170 python -m pytest -q -p no:cacheprovider tests/test_cuda.py 2>&1 | tail -15 >> "$out/gpu.txt"
else
  echo "pytest not installed here" >> "$out/gpu.txt"
fi
timeout 120 python bench/sim_throughput.py --batches ${BATCHES:-1000,10000,59049} --skip mujoco \
  --json "$out/sim_throughput.json" > "$out/sim_throughput.txt" 2>&1
timeout 200 python bench/plan_squat.py --devices cpu,cuda --json "$out/plan_squat.json" \
  > "$out/plan_squat.txt" 2>&1
# many plans at once: one after another vs in lockstep (plan.plan_many), on the GPU; then on the
# CPU, one after another, in lockstep and by one worker process per core (what `sweep` does)
timeout 100 python bench/plan_squat.py --devices cuda --cases "" --sweep ${SWEEP:-8} \
  --json "$out/plan_sweep.json" > "$out/plan_sweep.txt" 2>&1
timeout 200 python bench/plan_squat.py --devices cpu --cases "" --sweep ${SWEEP_CPU:-16} \
  --json "$out/plan_sweep_cpu.json" >> "$out/plan_sweep.txt" 2>&1
tail -n 40 "$out"/*.txt
