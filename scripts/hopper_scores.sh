#!/usr/bin/env bash
# The hopper score table of the README: every variant on the reference datasets of
# ../shared/data/hopper, extrinsic policy sac-medium, SEEDS seeds x EPISODES episodes.
#   scripts/hopper_scores.sh OUT [QUALITIES] [SEEDS] [EPISODES]
# e.g. scripts/hopper_scores.sh runs/scores "random medium medium-replay medium-expert" "0 1 2" 10
# Runs resume: finished training stages and finished evaluations (eval.json) are kept.
# LMBOPE_ALGOS="mbop bc" limits the variants (default: all six).
# Prints the table (markdown) at the end; scripts/score_table.py OUT prints it again.
set -euo pipefail
out=${1:?usage: scripts/hopper_scores.sh OUT [QUALITIES] [SEEDS] [EPISODES]}
qualities=${2:-random medium medium-replay medium-expert}
seeds=${3:-0 1 2}
episodes=${4:-10}
data=${LMBOPE_DATA:-../shared/data}/hopper
bin=${LMBOPE_BIN:-target/release/lmbope}
[ -x "$bin" ] || cargo build --release -q -p lmbope-cli
[ -f "$data/medium.hdf5" ] || { echo "missing reference data: $data (see the README)" >&2; exit 1; }
extrinsic=$data/policies/sac-medium.safetensors
for q in $qualities; do
  for s in $seeds; do
    for algo in ${LMBOPE_ALGOS:-l-mbop-e l-mbop mbop mopp mbop-e bc}; do
      run=$out/$q/$algo/seed$s
      ext=()
      case $algo in *-e) ext=(--extrinsic "$extrinsic");; esac
      "$bin" train --dataset "$data/$q.hdf5" --algo "$algo" "${ext[@]}" --seed "$s" \
        --cache "$out/cache" --out "$run" --quiet
      if [ ! -f "$run/eval/eval.json" ]; then
        "$bin" eval "$run" --episodes "$episodes" --threads 2 --json > /dev/null
      fi
      echo "$q $algo seed $s: $(python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(round(d['mean_normalized_score'],1))" "$run/eval/eval.json")"
    done
  done
done
python3 "$(dirname "$0")/score_table.py" "$out"
