#!/usr/bin/env bash
# Static checks, run by scripts/test.sh: the layer contract, lint, format and types.
# Usage: bash scripts/check.sh [python]   (the modern install's python by default)
set -uo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=${1:-$(scripts/setup_env.sh modern)}
bin=$(dirname "$py")
status=0
echo "--- import-linter (layers)"; "$bin/lint-imports" --no-cache || status=$?
echo "--- ruff check"; "$bin/ruff" check . || status=$?
echo "--- ruff format --check"; "$bin/ruff" format --check . || status=$?
# A fresh cache each run: a stale shared one has hidden the compiled kernel's stub before.
echo "--- mypy"; "$bin/mypy" --cache-dir "$(mktemp -d)" || status=$?
exit $status
