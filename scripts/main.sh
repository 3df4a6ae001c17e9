#!/usr/bin/env bash
# The README's main command: set up the modern install, then fly the demo.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=$(scripts/setup_env.sh modern)
exec "$py" -m evaluate.demo "$@"
