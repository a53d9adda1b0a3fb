#!/usr/bin/env bash
# The benchmarks (marl-bench: BENCHMARKS.md and BENCHMARKS.json at the repository root), set-up
# first where .venv or the package is missing. Arguments go to marl-bench (e.g. quick=true,
# suite=decision, threads=1).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import marl_api.cli.bench" 2>/dev/null; then
  bash scripts/setup.sh
fi
exec .venv/bin/python -m marl_api.cli.bench "$@"
