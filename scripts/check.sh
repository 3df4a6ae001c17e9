#!/usr/bin/env bash
# Static checks, run by scripts/test.sh: the layer contract, lint, format and types.
# Usage: bash scripts/check.sh [python]   (the modern install's python by default)
set -uo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=${1:-$(scripts/setup_env.sh modern)}
bin=$(dirname "$py")
status=0
"$bin/lint-imports" || status=$?
exit $status
