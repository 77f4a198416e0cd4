#!/usr/bin/env bash
# Installs the Debian 12 packages vlat's builds need, plus any packages given as arguments.
# Idempotent: asks apt only when something is missing. Runs apt-get directly as root, else via sudo.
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
  # env inside sudo: sudo drops the caller's environment by default.
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
