#!/usr/bin/env bash
# The README's test command: the static checks, then the whole suite in both installs.
#   checks:    the layer contract (import-linter), ruff and mypy, in the modern install
#   modern:    newest gymnasium 1.x + stable-baselines3 (everything but imitation)
#   imitation: imitation 1.0.1 with the gymnasium 0.29.1 / SB3 2.2.1 it pins
# Arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"` for the fast tier.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
status=0
py=$(scripts/setup_env.sh modern)
echo "=== static checks ==="
bash scripts/check.sh "$py" || status=$?
for flavour in modern imitation; do
  echo "=== test suite, $flavour install ==="
  py=$(scripts/setup_env.sh "$flavour")
  QUAD2D_FLAVOUR=$flavour "$py" -m pytest -q -p no:cacheprovider "$@" || status=$?
done
exit $status
