#!/usr/bin/env bash
# The README's test command: set up .venv/ and run the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/tools/venv.sh"
cd "$root"
exec .venv/bin/python -m pytest -q "$@" tests
