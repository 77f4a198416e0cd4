#!/usr/bin/env bash
# Builds and tests everything with clang++ (Debian 12: clang 14) and libstdc++, warnings as
# errors, in build-clang/ (override with VLAT_BUILD_DIR). Extra arguments go to ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh clang
BUILD=${VLAT_BUILD_DIR:-build-clang}
JOBS=${VLAT_JOBS:-$(nproc)}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_COMPILER=clang++ \
  -DVLAT_BUILD_TESTS=ON -DVLAT_BUILD_BENCHMARKS=ON -DVLAT_BUILD_EXAMPLES=ON -DVLAT_WERROR=ON
cmake --build "$BUILD" -j "$JOBS"
ctest --test-dir "$BUILD" --output-on-failure --no-tests=error -j "$JOBS" "$@"
