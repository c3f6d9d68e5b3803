#!/usr/bin/env bash
# The README's main-job command: set up .venv/, then run the demo (results in out/).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/tools/venv.sh"
cd "$root"
exec .venv/bin/python tools/demo.py "$@"
