#!/usr/bin/env bash
# Cross-compiles the SIMD tests (tests/kernels/simd_test.cpp and simd_nan_test.cpp, where the
# NEON vec specialisation is the native ABI) and the RNG tests (tests/core/rng_test.cpp: the
# documented seed-42 outputs must be bit-identical on AArch64) with aarch64-linux-gnu-g++
# -std=c++20 -O2, links them statically and runs them under qemu-aarch64. Also compiles all of
# <vlat/vlat.hpp> for AArch64.
#   bash scripts/check_aarch64.sh [--no-install] [out_dir]      (out_dir defaults to build/aarch64)
# Without --no-install the cross compiler and qemu are installed with apt-get when missing. With
# --no-install (the ctest entry) a missing cross compiler or qemu exits 77 (skipped).
# Only the catch2 and eigen3 directories are put on the include path (-isystem), never
# /usr/include itself, so no x86 system header can leak into the AArch64 build.
set -euo pipefail
cd "$(dirname "$0")/.."
install=1
if [ "${1:-}" = "--no-install" ]; then
  install=0
  shift
fi
OUT=${1:-build/aarch64}
CXX=${VLAT_AARCH64_CXX:-aarch64-linux-gnu-g++}
if ((install)); then
  bash scripts/deps.sh g++-aarch64-linux-gnu qemu-user catch2 libeigen3-dev
fi
if ! command -v "$CXX" >/dev/null; then
  echo "check_aarch64: $CXX not found (apt-get install g++-aarch64-linux-gnu); skipped"
  exit 77
fi

mkdir -p "$OUT/isystem"
ln -sfn /usr/include/catch2 "$OUT/isystem/catch2"
flags=(-std=c++20 -O2 -Wall -Wextra -Wpedantic -Werror -Iinclude -Itests
       -isystem "$OUT/isystem" -isystem /usr/include/eigen3)

echo "check_aarch64: $("$CXX" --version | head -n1)"
echo '#include <vlat/vlat.hpp>' | "$CXX" "${flags[@]}" -fsyntax-only -x c++ -
# The tests below cover every ABI in simd::available_abis; NEON must be among them.
printf '%s
' '#include <type_traits>' '#include <vlat/kernels/simd/vec.hpp>'   'static_assert(std::is_same_v<vlat::simd::abi::native, vlat::simd::abi::neon>, "NEON is not the native ABI");' |
  "$CXX" "${flags[@]}" -fsyntax-only -x c++ -
# The Catch2 main TU is the slow one (~15 s); rebuild it only when it or catch.hpp changes.
main_o="$OUT/catch_main.o"
if [ ! -f "$main_o" ] || [ tests/catch_main.cpp -nt "$main_o" ] || [ /usr/include/catch2/catch.hpp -nt "$main_o" ]; then
  "$CXX" "${flags[@]}" -c tests/catch_main.cpp -o "$main_o"
fi
"$CXX" "${flags[@]}" -static tests/kernels/simd_test.cpp tests/kernels/simd_nan_test.cpp tests/core/rng_test.cpp "$main_o" -o "$OUT/simd_test"
echo "check_aarch64: built $OUT/simd_test"

if ! command -v qemu-aarch64 >/dev/null; then
  echo "check_aarch64: qemu-aarch64 not found (apt-get install qemu-user); built but not run"
  exit $((install ? 0 : 77))
fi
log="$OUT/simd_test.log"
if ! qemu-aarch64 "$OUT/simd_test" >"$log" 2>&1; then
  tail -n 60 "$log"
  echo "check_aarch64: FAILED under qemu-aarch64 (full log: $log)"
  exit 1
fi
tail -n 2 "$log"
echo "check_aarch64: simd and rng tests passed under qemu-aarch64 with the NEON ABI"
