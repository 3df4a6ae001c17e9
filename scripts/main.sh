#!/usr/bin/env bash
# The README's main command: set up the modern install, then run the paper's evaluation
# (python -m evaluate.main; pass its options through, e.g. --from-scratch --trajectories 2000).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=$(scripts/setup_env.sh modern)
exec "$py" -m evaluate.main "$@"
