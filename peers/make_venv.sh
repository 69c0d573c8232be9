#!/usr/bin/env bash
# Make peers/.venv: the peers' own virtualenv (never the project's dependencies).
# Usage: bash peers/make_venv.sh   (idempotent; prints the interpreter's path)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$here/.venv"
if [ ! -f "$venv/.installed" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch==2.13.0          # the CPU wheel on disk
  "$venv/bin/pip" install -q -r "$here/requirements.txt"
  touch "$venv/.installed"
fi
echo "$venv/bin/python"
