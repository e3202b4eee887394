#!/usr/bin/env bash
# Dev tool: the 3-seed sensitivity table of issue 13 for one (dataset, variant) of the Table I
# grid. Re-evaluates the table's finished cells runs/table1/cells/DATASET__VARIANT__seed{0,1,2}
# (those whose trained run is on this machine) at one changed planning setting each, setting-major so that every setting
# gets its seeds before the next starts, then keeps the numbers in
# experiments/results/sensitivity/DATASET__VARIANT.json (scripts/sensitivity_table.py).
# Resumable: a finished setting of a run is kept (scripts/planning_sweep.sh).
#   scripts/sensitivity_queue.sh hopper-medium-expert l-mbop-e [EPISODES]
# LMBOPE_BIN names the binary (default target/debug/lmbope), LMBOPE_THREADS the episodes at once,
# CELLS the folder of the cells (default runs/table1/cells; e.g. runs/extrinsic_beta/cells, whose
# -E cells are the table's and keep their trained runs on the machine that ran them).
set -euo pipefail
cd "$(dirname "$0")/.."
ds=${1:?usage: scripts/sensitivity_queue.sh DATASET VARIANT [EPISODES]}
variant=${2:?variant}
episodes=${3:-10}
runs=""
for seed in 0 1 2; do
  cell=${CELLS:-runs/table1/cells}/${ds}__${variant}__seed$seed
  [ -e "$cell/result.json" ] || continue
  # A cell restored from the repository (scripts/table1_queue.sh restore) keeps its result only:
  # its trained run stayed on the machine that ran it.
  if [ -e "$cell/run/run.json" ]; then
    runs="$runs $cell/run"
  else
    echo "skipping $cell: no trained run on this machine (restored result only)" >&2
  fi
done
[ -n "$runs" ] || { echo "no finished cell of ${ds}__${variant} with its trained run in ${CELLS:-runs/table1/cells}" >&2; exit 2; }
# The settings of the README's sensitivity table, cheapest first (N = 1000 costs ten steps);
# the -E planners also with the paper's mix for their extrinsic arm.
settings=("--kappa 1" "--kappa 10" "--return-scale raw --kappa 0.1" "--beta 0" "--beta 0.9"
  "--sigma-m 0.5" "--sigma-m 2" "--k-q 10" "--horizon 5" "--horizon 20")
case "$variant" in *-e) settings+=("--extrinsic-beta 0.5") ;; esac
settings+=("--rollouts 1000")
for s in "${settings[@]}"; do
  # shellcheck disable=SC2086
  scripts/planning_sweep.sh "$episodes" "$runs" "$s"
done
# shellcheck disable=SC2086
python3 scripts/sensitivity_table.py $runs --keep "experiments/results/sensitivity/${ds}__${variant}.json"
