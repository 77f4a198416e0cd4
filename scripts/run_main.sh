#!/usr/bin/env bash
# Fresh Debian 12 machine -> the main example built and run on its defaults: a tour of the
# bundled tabletop world (the scripted expert and a random policy closed-loop on every suite,
# a perturbation sweep of the replay memorizer, and an episode strip PNG). Extra arguments go to
# the example: sim_tour [init_states_per_task = 10] [strip.png].
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh
BUILD=${VLAT_BUILD_DIR:-build/main}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=OFF -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=ON
cmake --build "$BUILD" -j "$(nproc)" --target sim_tour
if [ "$#" -eq 0 ]; then set -- 10 "$BUILD/sim_tour_strip.png"; fi
"$BUILD"/examples/sim_tour "$@"
