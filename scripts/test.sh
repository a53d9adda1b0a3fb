#!/usr/bin/env bash
# Lint and format check (ruff, configured in pyproject.toml), then run the test suite (set-up first where .venv or
# the package is missing). Arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import marl_api, pytest, hypothesis, xdist" 2>/dev/null || [ ! -x .venv/bin/ruff ]; then
  bash scripts/setup.sh
fi
.venv/bin/ruff check marl_api tests scripts
.venv/bin/ruff format --check marl_api tests scripts
exec .venv/bin/python -m pytest -n 2 -p no:cacheprovider "$@"
