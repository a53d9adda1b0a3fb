#!/usr/bin/env bash
# Lint and format check (ruff, configured in pyproject.toml), then run the test suite (set-up first where .venv or
# the package is missing). Arguments go to pytest; --quick first runs the quick tier only (-m "not slow": every
# module in about a minute, tests/conftest.py says which tests are left for the full suite, which CI runs).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import marl_api, pytest, hypothesis, xdist" 2>/dev/null || [ ! -x .venv/bin/ruff ]; then
  bash scripts/setup.sh
fi
.venv/bin/ruff check marl_api tests scripts
.venv/bin/ruff format --check marl_api tests scripts
tier=()
if [ "${1:-}" = "--quick" ]; then
  shift
  tier=(-m "not slow")
fi
exec .venv/bin/python -m pytest -n 2 -p no:cacheprovider "${tier[@]}" "$@"
