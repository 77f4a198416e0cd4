#!/usr/bin/env bash
# Fresh Debian 12 machine -> the flagship built and run on its defaults: expert demonstrations in
# the bundled tabletop world, a flow-matching policy trained from scratch on the CPU, closed-loop
# evaluation on init states 0-49 of every libero_spatial task with Wilson 95% intervals. Outputs
# (loss curve, checkpoint, policy, episode strip, results JSON) go to build/main/train_flow_policy/.
# Extra arguments go to the example (e.g. --quick, --full, --seed N); see docs/policies.md.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh
BUILD=${VLAT_BUILD_DIR:-build/main}
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DVLAT_BUILD_TESTS=OFF -DVLAT_BUILD_BENCHMARKS=OFF -DVLAT_BUILD_EXAMPLES=ON
cmake --build "$BUILD" -j "$(nproc)" --target train_flow_policy
OUT="$BUILD/train_flow_policy"
"$BUILD"/examples/train_flow_policy --out "$OUT" --json "$OUT/results.json" "$@"
