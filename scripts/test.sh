#!/usr/bin/env bash
# Fresh Debian 12 machine -> every default test passing. Installs dependencies, configures,
# builds the tests and runs them through ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh
BUILD=${VLAT_BUILD_DIR:-build/test}
JOBS=${VLAT_JOBS:-$(nproc)}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=ON -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=ON
cmake --build "$BUILD" -j "$JOBS"
ctest --test-dir "$BUILD" --output-on-failure --no-tests=error -j "$JOBS"
