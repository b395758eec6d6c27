#!/usr/bin/env bash
# The test command: lint, type-check (strict for the core), then pytest with warnings as errors.
# Fast suite by default; with CI=true (set by CI) or --all the slow tests run too.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
.venv/bin/mypy usm_autonomy/core usm_autonomy/config usm_autonomy/mission
if [ "${CI:-}" = "true" ] || [ "${1:-}" = "--all" ]; then
  exec .venv/bin/python -m pytest -q -m "slow or not slow"
fi
exec .venv/bin/python -m pytest -q
