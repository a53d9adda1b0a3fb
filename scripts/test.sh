#!/usr/bin/env bash
# Run the test suite (set-up first where .venv or the package is missing). Arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import marl_api, pytest, hypothesis, xdist" 2>/dev/null; then
  bash scripts/setup.sh
fi
exec .venv/bin/python -m pytest -n 2 -p no:cacheprovider "$@"
