#!/usr/bin/env bash
# The README's test command: the whole suite in both installs.
#   modern:    newest gymnasium 1.x + stable-baselines3 (everything but imitation)
#   imitation: imitation 1.0.1 with the gymnasium 0.29.1 / SB3 2.2.1 it pins
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
status=0
for flavour in modern imitation; do
  echo "=== test suite, $flavour install ==="
  py=$(scripts/setup_env.sh "$flavour")
  QUAD2D_FLAVOUR=$flavour "$py" -m pytest -q -p no:cacheprovider "$@" || status=$?
done
exit $status
