#!/usr/bin/env bash
# The flagship trained on 2 MPI ranks equals the flagship trained in one process on the same
# minibatches (within float rounding): same flags, then the two runs' files are compared: the
# live weights of the final checkpoints and the saved (EMA) policies, to 2e-5 absolute (measured:
# 2.2e-6 and 4.8e-7 after 24 steps; sharding the minibatch or its noise wrongly moves weights by
# ~lr = 1e-3 per step). The key-projection biases are left out of the live-weight comparison:
# softmax is invariant to them, so their exact gradient is 0 and AdamW turns the rounding noise
# of either run into steps of up to lr (measured 2.9e-5).
# Arguments: train_flow_policy, mpiexec, the mpiexec flags (one string), vlat_tensors_close, DIR.
set -euo pipefail
exe=$1 mpiexec=$2 mpiflags=$3 close=$4 dir=$5
rm -rf "$dir" && mkdir -p "$dir"
args=(--tasks 1 --demos 2 --steps 24 --batch 8 --eval-inits 1 --threads 1 --seed 5)
"$exe" "${args[@]}" --out "$dir/one" --json "$dir/one.json" > "$dir/one.log"
# shellcheck disable=SC2086
"$mpiexec" $mpiflags "$exe" "${args[@]}" --out "$dir/two" --json "$dir/two.json" > "$dir/two.log"
grep -q '"ranks":2' "$dir/two.json" || { echo "the 2-rank run did not report 2 ranks"; exit 1; }
"$close" "$dir/one/libero_spatial/checkpoint.safetensors" "$dir/two/libero_spatial/checkpoint.safetensors" 2e-5 \
  backbone. head. --exclude k_proj.bias
"$close" "$dir/one/libero_spatial/policy.safetensors" "$dir/two/libero_spatial/policy.safetensors" 2e-5
