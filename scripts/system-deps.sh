#!/usr/bin/env bash
# The system libraries the test suite needs beyond Python packages: OSMesa, so MuJoCo renders
# off-screen on the CPU in the simulator tests. Installs what is missing with apt-get when it
# can (root, with apt); otherwise stops at once with the exact command to run.
set -euo pipefail

have_library() {  # the dynamic linker's cache, as ctypes.util.find_library (PyOpenGL) reads it
  local ldconfig
  for ldconfig in ldconfig /sbin/ldconfig /usr/sbin/ldconfig; do
    if command -v "$ldconfig" >/dev/null 2>&1; then
      "$ldconfig" -p 2>/dev/null | grep -q "$1" && return 0
      return 1
    fi
  done
  return 1
}

missing=()
have_library 'libOSMesa\.so' || missing+=(libosmesa6)
[ "${#missing[@]}" -eq 0 ] && exit 0

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system packages the tests need: ${missing[*]}" >&2
  apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
  exit 0
fi
{
  echo "the tests need system packages that are not installed: ${missing[*]} (OSMesa, for"
  echo "MuJoCo's off-screen rendering). Install them, then run make test again:"
  echo "  sudo apt-get install -y ${missing[*]}   # Debian, Ubuntu"
  echo "  sudo dnf install -y mesa-libOSMesa   # Fedora"
} >&2
exit 1
