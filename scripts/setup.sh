#!/usr/bin/env bash
# Make .venv with torch 2.13.0 (CPU) first, then the package with its dev extra.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv
if ! .venv/bin/python - <<'PY' 2>/dev/null
import sys, torch
major, minor = (int(p) for p in torch.__version__.split("+")[0].split(".")[:2])
sys.exit(0 if (2, 3) <= (major, minor) < (2, 14) else 1)
PY
then
  .venv/bin/pip install -q torch==2.13.0
fi
.venv/bin/pip install -q -e ".[dev,pettingzoo,onnx,ray]"
