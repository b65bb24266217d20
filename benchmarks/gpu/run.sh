#!/usr/bin/env bash
# The CUDA check and timings in one command, for a session that is lent a GPU machine.
#
# Prepare once on the development machine (the GPU machine reaches no package registry; its
# image has Python 3.12 with numpy, numba, numba-cuda, torch, pytest, typer, rich, pyyaml, scipy,
# matplotlib, imageio and tensorboard, but not gymnasium, pydantic or mujoco):
#   bash benchmarks/gpu/run.sh --fetch-wheels      # downloads them into .whl/ (git-ignored)
# Then run it there with .whl carried, e.g. with the device tool:
#   run(command="bash benchmarks/gpu/run.sh", carry=[".whl"], timeout_s=560)
# The fish env is CPU-only (its moving fluid window shifts host populations) and the batched jet
# env too (the nozzle is driven on host populations), so neither is timed here.
# Each step has its own time limit (about 8.5 min in all); output and JSON go to $OUT
# (default /tmp/mlprl-gpu). Record the figures in docs/performance.md with the GPU's name.
set -uo pipefail
cd "$(dirname "$0")/../.."

if [[ "${1:-}" == "--fetch-wheels" ]]; then
  # versions of the project's venv; --no-deps: each needed dependency is named
  pkgs=(gymnasium==1.4.0 farama-notifications==0.0.6 pydantic==2.14.4 pydantic_core==2.50.5
        annotated-types==0.8.0 typing-inspection==0.4.5 mujoco==4.1.0 mujoco-core==4.1.0
        glfw==2.11.1 PyOpenGL==4.0.0)
  mkdir -p .whl
  grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
  python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform manylinux1_x86_64 -d .whl "${pkgs[@]}"
  exit $?
fi

out="${OUT:-/tmp/mlprl-gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1 MPLBACKEND=Agg
unset NUMBA_ENABLE_CUDASIM
if compgen -G ".whl/*.whl" > /dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/mlprl-site .whl/*.whl || { echo "installing .whl failed" >&2; exit 1; }
  export PYTHONPATH=/tmp/mlprl-site
fi
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"

failed=0
step() {  # step NAME LIMIT_S COMMAND...: output in $out/NAME.txt, its tail on stdout
  local name=$1 limit=$2
  shift 2
  echo "== $name (limit ${limit} s) $(date -u +%T)"
  timeout "$limit" "$@" > "$out/$name.txt" 2>&1
  local rc=$?
  echo "rc=$rc"
  tail -n 30 "$out/$name.txt"
  [[ $rc -eq 0 ]] || failed=1
}

step host 60 bash -c 'nvidia-smi; lscpu | grep -E "Model name|^CPU\(s\)|L3"; python3 -c "
import sys, numpy, numba, torch
print(sys.version.split()[0], \"numpy\", numpy.__version__, \"numba\", numba.__version__, \"torch\", torch.__version__)
from numba import cuda
print(\"cuda available:\", cuda.is_available()); cuda.detect()
import mlprl, gymnasium, pydantic; print(\"mlprl imports\")"'
# the CUDA kernels against the NumPy oracle on the device (tests/test_lbm_kernels.py, skipped
# where no GPU is visible), and the simulator test
step tests 150 python3 -m pytest -q -p no:cacheprovider -o addopts="" tests/test_lbm_kernels.py -k cuda
# kernels: MLUPS and the device's copy-bandwidth roofline (one JSON object)
step bench-lbm 120 python3 -m mlprl.cli bench lbm --device cuda --json
# the jet env's control step on the paper ladder (the paper: 0.72 s at 1000x2000, RTX 3090)
step bench-env-jfc-paper 120 python3 -m mlprl.cli bench env --env jfc --ladder paper --device cuda --json
step bench-env-jfc-cpu 80 python3 -m mlprl.cli bench env --env jfc --ladder cpu --device cuda --json
echo "== done $(date -u +%T), failed=$failed; files in $out"
exit "$failed"
