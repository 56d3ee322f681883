#!/usr/bin/env bash
# Run .ci/run on a clone-like copy of this checkout (no .git, node_modules, build stamps or
# caches), in a private virtualenv so the current Python environment is left alone.
#
#   scripts/ci_local.sh [DEST]      (default DEST: /tmp/hoconv-citest; it is replaced)
set -euo pipefail
src="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="${1:-/tmp/hoconv-citest}"
case "$dest" in /|"$src"|"$src"/*) echo "scripts/ci_local.sh: refusing DEST=$dest" >&2; exit 2;; esac
rm -rf "$dest"
mkdir -p "$dest"
tar -C "$src" \
  --exclude=./.git --exclude=./tests/js/node_modules --exclude=./build --exclude='./.venv*' \
  --exclude='*.egg-info' --exclude='__pycache__' --exclude=./.pytest_cache --exclude=./out \
  --exclude='./benchmarks/results/*.tmp' -cf - . | tar -C "$dest" -xf -
cd "$dest"
start=$(date +%s)
status=0
CI=true CI_VENV="${CI_VENV:-1}" bash .ci/run || status=$?
echo "scripts/ci_local.sh: .ci/run exited $status after $(( $(date +%s) - start )) s in $dest"
exit "$status"
