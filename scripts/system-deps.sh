#!/usr/bin/env bash
# The system packages the test suite needs beyond Python packages: OSMesa, so MuJoCo renders
# off-screen on the CPU in the simulator tests, and FFmpeg's shared libraries, so torchcodec
# (lerobot's video decoder) loads instead of printing its loading traceback and leaving
# lerobot to decode with PyAV; and Chromium, whose headless mode renders the HTML report of
# `fierce report` in the view tests. Installs what is missing with apt-get when it can (root,
# with apt); otherwise stops at once with the exact command to run.
set -euo pipefail

have_library() {  # the dynamic linker's cache, as ctypes.util.find_library (PyOpenGL) reads it
  local ldconfig
  for ldconfig in ldconfig /sbin/ldconfig /usr/sbin/ldconfig; do
    if command -v "$ldconfig" >/dev/null 2>&1; then
      "$ldconfig" -p 2>/dev/null | grep "$1" >/dev/null && return 0  # all read: no SIGPIPE
      return 1
    fi
  done
  return 1
}

# The FFmpeg major versions torchcodec loads (8 to 4), each as the soname numbers of these
# libraries; Debian and Ubuntu name each package by its soname (libavcodec59: FFmpeg 5).
FFMPEG_LIBRARIES=(avutil avcodec avformat avdevice avfilter swscale swresample)
FFMPEG_VERSIONS=(
  "60 62 62 62 11 9 6"  # FFmpeg 8
  "59 61 61 61 10 8 5"  # FFmpeg 7 (Debian 13)
  "58 60 60 60 9 7 4"   # FFmpeg 6 (Ubuntu 24.04)
  "57 59 59 59 8 6 4"   # FFmpeg 5 (Debian 12)
  "56 58 58 58 7 5 3"   # FFmpeg 4 (Ubuntu 22.04)
)

ffmpeg_names() {  # the seven names of one version: "$1" its numbers, "$2" between name and number
  local numbers i
  read -ra numbers <<<"$1"
  for i in "${!FFMPEG_LIBRARIES[@]}"; do
    printf '%s\n' "lib${FFMPEG_LIBRARIES[$i]}$2${numbers[$i]}"
  done
}

have_ffmpeg() {  # every library of one supported version is installed
  local version name
  for version in "${FFMPEG_VERSIONS[@]}"; do
    for name in $(ffmpeg_names "$version" '.so.'); do
      have_library "${name//./\\.} " || continue 2
    done
    return 0
  done
  return 1
}

apt_has() {  # apt can install the package "$1" (a real package, not only a name provided)
  apt-cache show --no-all-versions "$1" 2>/dev/null | grep '^Package:' >/dev/null
}

ffmpeg_packages() {  # the packages of the newest supported version apt has, if any
  local version name
  command -v apt-cache >/dev/null 2>&1 || return 1
  for version in "${FFMPEG_VERSIONS[@]}"; do
    for name in $(ffmpeg_names "$version" ''); do
      apt_has "$name" || continue 2
    done
    ffmpeg_names "$version" '' | xargs
    return 0
  done
  return 1
}

have_chromium() {  # a Chromium or Chrome the view tests can run headless (tests/test_view.py)
  local name
  for name in chromium chromium-browser google-chrome google-chrome-stable; do
    command -v "$name" >/dev/null 2>&1 && return 0
  done
  return 1
}

missing=()
have_library 'libOSMesa\.so' || missing+=(libosmesa6)
have_chromium || missing+=(chromium)
need_ffmpeg=false
have_ffmpeg || need_ffmpeg=true
[ "${#missing[@]}" -eq 0 ] && ! "$need_ffmpeg" && exit 0

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  apt-get update -qq >&2
  if "$need_ffmpeg"; then
    if ! ffmpeg="$(ffmpeg_packages)"; then
      echo "apt knows no FFmpeg 4 to 8 shared libraries (libavcodec58 to libavcodec62)" >&2
      exit 1
    fi
    read -ra ffmpeg_list <<<"$ffmpeg"
    missing+=("${ffmpeg_list[@]}")
  fi
  echo "installing system packages the tests need: ${missing[*]}" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
  exit 0
fi
{
  echo "the tests need system packages that are not installed. Install them, then run make"
  echo "test again:"
  if [[ " ${missing[*]} " == *" libosmesa6 "* ]]; then
    echo "- OSMesa, for MuJoCo's off-screen rendering:"
    echo "    sudo apt-get install -y libosmesa6   # Debian, Ubuntu"
    echo "    sudo dnf install -y mesa-libOSMesa   # Fedora"
  fi
  if [[ " ${missing[*]} " == *" chromium "* ]]; then
    echo "- Chromium, whose headless mode renders the HTML report in the view tests:"
    echo "    sudo apt-get install -y chromium   # Debian"
    echo "    sudo snap install chromium   # Ubuntu"
    echo "    sudo dnf install -y chromium   # Fedora"
  fi
  if "$need_ffmpeg"; then
    echo "- FFmpeg 4 to 8's shared libraries (libavutil, libavcodec, libavformat, libavdevice,"
    echo "  libavfilter, libswscale, libswresample of one version), for torchcodec:"
    if ffmpeg="$(ffmpeg_packages)"; then
      echo "    sudo apt-get install -y $ffmpeg"
    else
      echo "    sudo apt-get install -y $(ffmpeg_names "${FFMPEG_VERSIONS[3]}" '' | xargs)   # Debian 12"
    fi
  fi
} >&2
exit 1
