#!/usr/bin/env bash
# Prepare .venv from the project's own files (pyproject.toml + uv.lock) and print the path of
# its bin directory. Arguments go to `uv sync` (e.g. --extra sim); without them, packages
# already in .venv that the lock does not need are left alone (--inexact). Finds a Python >= 3.12 on its own: $FIERCE_PYTHON, python3.12, python3.13,
# python3, python on PATH, then the oldest pyenv-installed 3.12+ (pyenv shims of versions that
# are installed but not selected do not run, so each candidate is tried, not just found).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

usable() { "$1" -c 'import sys; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; }

find_python() {
  local candidate
  for candidate in "${FIERCE_PYTHON:-}" python3.12 python3.13 python3 python; do
    [ -n "$candidate" ] || continue
    if command -v "$candidate" >/dev/null 2>&1 && usable "$candidate"; then
      command -v "$candidate"; return 0
    fi
  done
  if command -v pyenv >/dev/null 2>&1; then
    local version
    # 3.12 first (what lerobot 0.6 is built for), then newer
    for version in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.(1[2-9]|[2-9][0-9])(\.[0-9]+)?$' | sort -V); do
      candidate="$(pyenv prefix "$version")/bin/python"
      if usable "$candidate"; then echo "$candidate"; return 0; fi
    done
  fi
  return 1
}

python="$(find_python)" || {
  echo "fierce needs Python >= 3.12: install python3.12 (or set FIERCE_PYTHON to one)" >&2
  exit 1
}

uv="$(command -v uv 2>/dev/null || true)"
if [ -z "$uv" ]; then
  # no uv on PATH: install it into a private tool environment
  tools="$root/.venv-tools"
  [ -x "$tools/bin/uv" ] || {
    "$python" -m venv "$tools" >&2
    "$tools/bin/pip" install --quiet --disable-pip-version-check 'uv>=0.5' >&2
  }
  uv="$tools/bin/uv"
fi

[ "$#" -gt 0 ] || set -- --inexact
# --compile-bytecode: uv installs sources only, and where PYTHONDONTWRITEBYTECODE is set (CI
# images often do) every process would compile torch and lerobot from source on import
# (measured: `import lerobot.datasets` 42 s before, 19 s after; a worker process pays it too)
UV_PYTHON="$python" "$uv" sync --locked --quiet --compile-bytecode "$@" >&2
echo "$root/.venv/bin"
