#!/usr/bin/env bash
# Fresh Debian 12 machine -> the main example built and run on its defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh
BUILD=${VLAT_BUILD_DIR:-build/main}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=OFF -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=ON
cmake --build "$BUILD" -j "$(nproc)" --target hello_vlat
"$BUILD"/examples/hello_vlat "$@"
