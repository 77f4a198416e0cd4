#!/usr/bin/env bash
# Fresh Debian 12 machine -> every default test passing. Installs dependencies, configures,
# builds the tests (plus the examples and the per-header hygiene TUs) and runs them through
# ctest; [slow] test cases are not registered (-DVLAT_SLOW_TESTS=ON registers them).
# Environment: VLAT_BUILD_DIR (default build/test), VLAT_JOBS (default nproc),
# VLAT_WERROR=ON to turn warnings into errors (CI does). Extra arguments go to ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
bash scripts/deps.sh
BUILD=${VLAT_BUILD_DIR:-build/test}
JOBS=${VLAT_JOBS:-$(nproc)}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=ON -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=ON \
  -DVLAT_WERROR="${VLAT_WERROR:-OFF}"
cmake --build "$BUILD" -j "$JOBS"
ctest --test-dir "$BUILD" --output-on-failure --no-tests=error -j "$JOBS" "$@"
echo "test.sh: passed in $((SECONDS - start)) s"
