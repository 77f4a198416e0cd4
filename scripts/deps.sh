#!/usr/bin/env bash
# Installs the Debian 12 packages vlat's builds need. Idempotent: installs only what is missing.
set -euo pipefail
pkgs=(cmake ninja-build g++ libeigen3-dev catch2 libbenchmark-dev)
pkgs+=("$@")
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
