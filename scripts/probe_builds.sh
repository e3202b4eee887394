#!/usr/bin/env bash
# Dev tool: the size and overflow probes of the faults issue against the debug and the release
# build, which must behave the same (the same exit code and message; debug builds check integer
# overflow, release builds do not, so only up-front checks keep them equal). Trains a tiny run
# on the demo data first. Exits 1 when the builds differ.
#
#   cargo build --workspace && cargo build --release -p lmbope-cli && scripts/probe_builds.sh
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cat > "$tmp/tiny.toml" <<'TOML'
[latent]
hidden = [16]
max_epochs = 1
[bc]
hidden = [16]
max_epochs = 1
[fqe]
hidden = [16]
max_steps = 20
warm_start_steps = 5
log_every = 10
TOML
target/release/lmbope train --algo l-mbop-e --dataset experiments/demo_data/hopper-medium-replay-15k.hdf5 \
  --extrinsic experiments/demo_data/sac-medium.safetensors --config "$tmp/tiny.toml" \
  --out "$tmp/run" --quiet 2> /dev/null
probes() { # bin
  local u=18446744073709551615
  while read -r flags; do
    # shellcheck disable=SC2086
    out=$(timeout 120 "$1" eval "$tmp/run" $flags --out "$tmp/eval" 2>&1 > /dev/null) && rc=0 || rc=$?
    # Timings differ between builds; everything else must not.
    echo "rc=$rc :: $flags :: $(echo "$out" | tail -n 1 | sed 's/[0-9.]* ms\/step//')"
  done <<FLAGS
--rollouts 9223372036854775807 --episodes 1 --max-steps 2
--horizon $u --episodes 1 --max-steps 2
--k-q $u --episodes 1 --max-steps 2
--seed $u --episodes 1 --max-steps 2
--episodes 100000000000 --max-steps 2
--episodes 1 --max-steps $u --rollouts 4 --horizon 2
--rollouts 4000000 --horizon 4000000 --episodes 1 --max-steps 2
--kappa=-2 --episodes 1 --max-steps 2
--sigma-m 1e308 --episodes 1 --max-steps 2
--beta 2 --episodes 1 --max-steps 2
FLAGS
}
probes target/debug/lmbope > "$tmp/debug.txt"
probes target/release/lmbope > "$tmp/release.txt"
cat "$tmp/release.txt"
if diff "$tmp/debug.txt" "$tmp/release.txt"; then echo "debug and release behave the same"; else exit 1; fi
