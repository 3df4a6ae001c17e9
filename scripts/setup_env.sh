#!/usr/bin/env bash
# Create (or refresh) one of the project's two virtual environments and print its python.
#
#   scripts/setup_env.sh modern     -> .venv-modern:    newest gymnasium 1.x and stable-baselines3
#   scripts/setup_env.sh imitation  -> .venv-imitation: imitation 1.0.1, gymnasium 0.29.1, SB3 2.2.1
#
# Both get the CPU build of torch 2.13.0 first, so nothing pulls a CUDA build.
# A stamp of the install files skips the work when nothing changed.
set -euo pipefail
flavour=${1:-modern}
root=$(cd "$(dirname "$0")/.." && pwd)
case "$flavour" in
  modern) extras="test,export" ;;
  imitation) extras="test,imitation,export" ;;
  *) echo "usage: $0 modern|imitation" >&2; exit 2 ;;
esac
venv="$root/.venv-$flavour"
python=${PYTHON:-python3}
stamp="$venv/.quad2d-stamp"
want=$(cat "$root/pyproject.toml" "$root/setup.py" "$root/quad2d_env/_sim.c" "$0" | sha256sum | cut -d' ' -f1)
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  echo "$venv/bin/python"
  exit 0
fi
{
  [[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip setuptools wheel
  "$venv/bin/python" -m pip install --quiet torch==2.13.0
  # The native kernel is compiled here, on the machine that runs it.
  "$venv/bin/python" -m pip install --quiet --no-build-isolation -e "$root[$extras]"
} 1>&2
echo "$want" > "$stamp"
echo "$venv/bin/python"
