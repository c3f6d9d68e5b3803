#!/usr/bin/env bash
# Usage: bash tools/venv_bpy.sh VERSION   (e.g. 4.5.17)
# Create (or reuse) .venv-bpy<MAJOR><MINOR>/ (4.5.17 -> .venv-bpy45/) for running tests/blender
# under another Blender: requirements.txt and constraints.txt with bpy==VERSION instead of
# their bpy pin and without torch (only training/ needs it). Re-installs only when the version
# or either file changed. Prints the venv's python path on the last line of stdout.
set -euo pipefail
version="${1:?usage: tools/venv_bpy.sh VERSION (e.g. 4.5.17)}"
[[ "$version" =~ ^([0-9]+)\.([0-9]+)\.[0-9]+$ ]] || {
  echo "tools/venv_bpy.sh: '$version' is not a bpy version like 4.5.17" >&2; exit 2; }
venv=".venv-bpy${BASH_REMATCH[1]}${BASH_REMATCH[2]}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
stamp="$venv/.rbm-requirements.sha256"
want="$( (echo "bpy==$version"; cat requirements.txt constraints.txt) | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  grep -Ev '^(bpy|torch)==' requirements.txt > "$venv/requirements.txt"
  echo "bpy==$version" >> "$venv/requirements.txt"
  grep -Ev '^(bpy|torch)==' constraints.txt > "$venv/constraints.txt"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$venv/requirements.txt" -c "$venv/constraints.txt"
  echo "$want" > "$stamp"
fi
echo "$root/$venv/bin/python"
