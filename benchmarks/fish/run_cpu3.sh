#!/usr/bin/env bash
# Progressive SAC (cpu3 ladder) against plain SAC (50 cells/m), equal training wall time, two
# seeds each (configs/fish-cpu3.yaml), then the report. Rerunning the script continues every
# unfinished run from its newest checkpoint (mlprl train --resume) and skips finished ones.
#   nice -n 19 benchmarks/fish/run_cpu3.sh [OUT_DIR] [extra --set overrides...]
# Runs one training at a time (seed 0: progressive, sac; seed 1: progressive, sac), one simulation
# and one torch thread each. Each SAC run trains for the training wall time its seed's progressive
# run recorded (schedule.sac_seconds = that run's train_wall_s; the config's sac_steps is lifted). SIGTERM/SIGINT: the running training checkpoints and exits with
# status interrupted; the script stops there, and rerunning it resumes that run.
# Seed 0 of both methods trains on commit 36e69dc (the LBM kernels before 7a93a1f, which made the
# LBM levels 1.6x cheaper): resume an unfinished seed-0 run from that code first
# (PYTHONPATH=/work/old/src, a worktree of 36e69dc; docs/results.md, fish section), since this
# script resumes with the checkout's code.
set -euo pipefail
export NUMBA_NUM_THREADS="${NUMBA_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
out="${1:-runs/fish-cpu3}"
shift || true
mlprl="${MLPRL:-.venv/bin/mlprl}"
mkdir -p "$out"
dirs=()
for seed in 0 1; do
  for method in progressive sac; do
    existing=$(ls -d "$out"/fish__"$method"__"$seed"__* 2>/dev/null | head -n 1 || true)
    if [[ -n "$existing" ]]; then
      "$mlprl" train --resume "$existing" --quiet
    else
      sets=(--set "method=$method" --set "seed=$seed")
      if [[ "$method" == sac ]]; then
        # Equal training wall time: SAC trains for the seconds the same seed's progressive run
        # recorded (its train_wall_s), with a step budget that does not bind first.
        prog="${dirs[-1]}"
        wall=$("${mlprl%/mlprl}/python" -c 'import json,sys; d=json.load(open(sys.argv[1])); assert d["status"]=="finished", d["status"]; print(round(d["train_wall_s"], 1))' "$prog/run.json")
        sets+=(--set "schedule.sac_seconds=$wall" --set "schedule.sac_steps=100000000")
      fi
      for extra in "$@"; do sets+=(--set "$extra"); done
      "$mlprl" train configs/fish-cpu3.yaml --out "$out" --quiet "${sets[@]}"
      existing=$(ls -d "$out"/fish__"$method"__"$seed"__* | head -n 1)
    fi
    dirs+=("$existing")
  done
done
"$mlprl" report "${dirs[@]}" --out "$out/report"
