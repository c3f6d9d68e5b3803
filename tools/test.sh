#!/usr/bin/env bash
# The README's test command: set up .venv/ and run the whole test suite, then tests/blender
# again under each older Blender LTS in RBM_OTHER_BPY (bpy module versions; set it empty to
# skip), each in its own venv from tools/venv_bpy.sh. Fails if any stage fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/tools/venv.sh"
cd "$root"
bpy_version() { "$1" -c 'import importlib.metadata as m; print(m.version("bpy"))'; }
echo "== tests/ with bpy $(bpy_version .venv/bin/python)"
status=0
.venv/bin/python -m pytest -q "$@" tests || status=$?
for version in ${RBM_OTHER_BPY-4.5.17 4.2.23}; do
  python="$(bash tools/venv_bpy.sh "$version" | tail -n 1)"
  echo "== tests/blender with bpy $(bpy_version "$python")"
  "$python" -m pytest -q "$@" tests/blender || { rc=$?; [ "$status" -ne 0 ] || status=$rc; }
done
exit "$status"
