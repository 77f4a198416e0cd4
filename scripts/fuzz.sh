#!/usr/bin/env bash
# Bounded libFuzzer runs of every fuzz target (fuzz/fuzz_<name>.cpp; fuzz/fuzz_targets.cmake):
# installs clang 14 and its runtime (libFuzzer, ASan, UBSan), configures a clang build dir,
# builds only the fuzz binaries and runs the ctest entries labelled `fuzz`: each target fuzzes
# for VLAT_FUZZ_SECONDS (default 10) from its committed corpus, writing new inputs into the build
# dir. A crash, sanitizer report or property violation fails the run and leaves the input as
# crash-*/leak-* in the build dir's tests/ directory.
# Environment: VLAT_FUZZ_BUILD_DIR (default build/fuzz), VLAT_FUZZ_SECONDS, VLAT_JOBS (default
# nproc). Extra arguments go to ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
bash scripts/deps.sh clang-14 libclang-rt-14-dev
BUILD=${VLAT_FUZZ_BUILD_DIR:-build/fuzz}
JOBS=${VLAT_JOBS:-$(nproc)}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=ON -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=OFF -DVLAT_WERROR=ON \
  -DVLAT_FUZZ_SECONDS="${VLAT_FUZZ_SECONDS:-10}"
TARGETS=$(ninja -C "$BUILD" -t targets all | sed -n 's/^\(fuzz_[a-z0-9]*\): .*/\1/p' | grep -v '_replay$' | sort -u)
[ -n "$TARGETS" ] || { echo "fuzz.sh: no fuzz targets (is the compiler clang?)" >&2; exit 1; }
# shellcheck disable=SC2086
cmake --build "$BUILD" -j "$JOBS" --target $TARGETS
ctest --test-dir "$BUILD" --output-on-failure --no-tests=error -j "$JOBS" -L '^fuzz$' "$@"
echo "fuzz.sh: passed in $((SECONDS - start)) s"
