#!/usr/bin/env bash
# On a machine with a GPU, in one command of under 8 minutes: the GPU tests (tests/test_gpu.py: the
# CPU's numbers on the GPU), the benchmark suites on the GPU (sizes of configs/bench/gpu.yaml; report
# BENCHMARKS_GPU.md and .json) and the default training run on it (checkpoints/gpu_default_<time>), timed.
# PYTHON: an interpreter whose torch is a CUDA build with marl_api importable (default .venv/bin/python;
# scripts/setup.sh installs the CPU build of torch, so a GPU machine brings its own).
set -euo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-.venv/bin/python}"
device="${DEVICE:-cuda}"
if ! "$python" -c "import sys, torch, marl_api; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "gpu_check: $python has no torch that sees a GPU (or no marl_api): nothing to check here" >&2
  exit 2
fi
"$python" -c "import torch; print('gpu_check:', torch.cuda.get_device_name(), 'torch', torch.__version__)"
MARL_TEST_DEVICE="$device" timeout 120 "$python" -m pytest -p no:cacheprovider -q -m gpu tests/test_gpu.py
timeout 150 "$python" -m marl_api.cli.bench bench=gpu device="$device" output=BENCHMARKS_GPU.md \
  'hydra.run.dir=outputs/gpu_check/bench'
start=$(date +%s)
status=0
timeout 180 "$python" -c "import sys; sys.argv[0] = 'marl-train'; from marl_api.cli.train import console; console()" \
  device="$device" name="gpu_default_$(date +%Y%m%d_%H%M%S)" trainer.gif=false progress=false || status=$?
echo "gpu_check: the default training run took $(( $(date +%s) - start )) s on $device (exit $status; 124: stopped at 180 s)"
exit "$status"
