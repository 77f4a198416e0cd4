#!/usr/bin/env bash
# Installs the benchmark peers (OpenBLAS, oneDNN, LibTorch), builds every bench/bench_<area>.cpp
# and runs each binary with --benchmark_min_time=0.5. Extra arguments go to every binary
# (e.g. --benchmark_filter=dot/). JSON results land in $BUILD/results/<binary>.json.
# Peers run single-threaded, like vlat, unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are set.
set -euo pipefail
cd "$(dirname "$0")/.."
# dnnl-config.cmake looks for OpenCL, so its headers and loader come with libdnnl-dev here.
bash scripts/deps.sh libopenblas-dev libdnnl-dev libtorch-dev ocl-icd-opencl-dev opencl-headers
BUILD=${VLAT_BUILD_DIR:-build/bench}
JOBS=${VLAT_JOBS:-$(nproc)}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=OFF -DVLAT_BUILD_BENCHMARKS=ON -DVLAT_BUILD_EXAMPLES=OFF
cmake --build "$BUILD" -j "$JOBS"
mkdir -p "$BUILD/results"
shopt -s nullglob
ran=0
for b in "$BUILD"/bench/bench_*; do
  [ -f "$b" ] && [ -x "$b" ] || continue
  name=$(basename "$b")
  echo "=== $name"
  # OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE overrides would make OpenBLAS pick kernels for another CPU.
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE \
    OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" \
    "$b" --benchmark_min_time=0.5 --benchmark_out="$BUILD/results/$name.json" --benchmark_out_format=json "$@"
  ran=$((ran + 1))
done
if ((ran == 0)); then
  echo "bench.sh: no bench binaries found under $BUILD/bench" >&2
  exit 1
fi
