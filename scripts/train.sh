#!/usr/bin/env bash
# The main job: marl-train (default: 10x10 grid, 3 spiders, 6 random flies; 4 iterations, about 8 minutes on 2
# cores), set-up first where .venv or the package is missing. Arguments go to marl-train
# (e.g. trainer=smoke, name=<run>, resume=checkpoints/<run>).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import marl_api.cli.train" 2>/dev/null; then
  bash scripts/setup.sh
fi
exec .venv/bin/python -m marl_api.cli.train "$@"
