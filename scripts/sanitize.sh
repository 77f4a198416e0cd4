#!/usr/bin/env bash
# The unit tests of the library's lower layers under AddressSanitizer + UndefinedBehaviorSanitizer
# (g++, -O1 -g, assertions on: no NDEBUG). Any report fails the run: UBSan does not recover,
# ASan aborts on the first error, LeakSanitizer reports leaks at exit.
# Covered: the test executables vlat_tests_{core,io,train} (every TEST_CASE except [slow]) and
# the fuzz corpus replays (fuzz_*_replay: safetensors, checkpoint JSON, datasets). Not covered, to
# keep the CI job near 10 minutes on 2 cores: sim, kernels, layers, heads, policies, recipes,
# examples, benchmarks, doc examples, consumers (docs/building.md, "Sanitizers", gives the
# reasons and the measured time).
# Environment: VLAT_SAN_BUILD_DIR (default build/sanitize), VLAT_JOBS (default nproc).
# Extra arguments go to ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
bash scripts/deps.sh
BUILD=${VLAT_SAN_BUILD_DIR:-build/sanitize}
JOBS=${VLAT_JOBS:-$(nproc)}
SAN="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
AREAS=(core io train)
TARGETS=()
for a in "${AREAS[@]}"; do TARGETS+=("vlat_tests_$a"); done
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O1 -g" \
  -DCMAKE_CXX_FLAGS="$SAN" -DCMAKE_EXE_LINKER_FLAGS="$SAN" \
  -DVLAT_BUILD_TESTS=ON -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=OFF -DVLAT_WERROR=ON
REPLAYS=$(ninja -C "$BUILD" -t targets all | sed -n 's/^\(fuzz_[a-z0-9_]*_replay\): .*/\1/p' | sort -u)
# shellcheck disable=SC2086
cmake --build "$BUILD" -j "$JOBS" --target "${TARGETS[@]}" $REPLAYS
label="^($(IFS='|'; echo "${TARGETS[*]}")|fuzz_replay)\$"
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
ctest --test-dir "$BUILD" --output-on-failure --no-tests=error -j "$JOBS" -L "$label" "$@"
echo "sanitize.sh: passed in $((SECONDS - start)) s"
