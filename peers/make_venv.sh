#!/usr/bin/env bash
# Make a peer's own virtualenv, peers/.venv-NAME, from peers/requirements-NAME.txt
# (never the project's dependencies). NAME: sb3 (default) or imitation.
# Usage: bash peers/make_venv.sh [sb3|imitation]   (idempotent; prints the interpreter's path)
set -euo pipefail
name="${1:-sb3}"
here="$(cd "$(dirname "$0")" && pwd)"
req="$here/requirements-$name.txt"
if [ ! -f "$req" ]; then
  echo "make_venv.sh: no peer '$name' (allowed: sb3, imitation)" >&2
  exit 2
fi
venv="$here/.venv-$name"
if [ ! -f "$venv/.installed" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch==2.13.0          # the CPU wheel on disk
  "$venv/bin/pip" install -q -r "$req"
  touch "$venv/.installed"
fi
echo "$venv/bin/python"
