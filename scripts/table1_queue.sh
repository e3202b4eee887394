#!/usr/bin/env bash
# Dev tool: runs experiments/$EXP.toml (EXP: table1, the default, table1_halfcheetah,
# table1_quadruped, table1_humanoid, component_swap, critic_sensitivity or extrinsic_beta) one (dataset, training seed) at a time, every variant of that pair together
# (they share the pair's stages through the cache), in the order the README's claims need
# them, and keeps every finished cell's result.json in the repository
# (experiments/results/$EXP/, compact JSON), so that the table grows across machines that lose
# runs/. Every table shares the cache runs/table1/cache. Any other experiment file can be kept
# and restored (save, restore), not queued.
#
#   scripts/table1_queue.sh restore            # committed results -> runs/$EXP (skipped cells)
#   scripts/table1_queue.sh run LANE [LANES]   # run the pairs p with p % LANES == LANE, then
#                                              # every other pair no lane holds (the DMC tables
#                                              # remake their data first if it is missing)
#   scripts/table1_queue.sh save               # runs/$EXP results -> experiments/results/$EXP,
#                                              # with the table over them (report.md, report.csv)
#
# ONLY_VARIANTS="a b" limits a run to those variants, SEEDS="0" to those training seeds (default
# "0 1 2": seed 0 of every dataset first fills each row of a table once). LMBOPE (default: target/debug/lmbope)
# names the binary; copy it elsewhere first if you will rebuild while the queue runs. Each lane
# is resumable: a killed cell starts again, a finished one is skipped. Saves from several lanes
# take turns (`experiment keep` locks the kept folder).
set -euo pipefail
cd "$(dirname "$0")/.."
EXP=${EXP:-table1}
OUT=${OUT:-runs/$EXP}
KEEP=experiments/results/$EXP
BIN=${LMBOPE:-target/debug/lmbope}
VARIANTS=(bc mbop mopp l-mbop mbop-e l-mbop-e)
# Claim order: where planning can matter first (medium-replay, medium-expert), then random,
# walker2d, and medium (where every variant ties) last.
case "$EXP" in
  table1) GROUPS_=("hopper-medium-replay hopper-medium-expert"
    "hopper-random walker2d-medium-expert walker2d-medium-replay walker2d-random"
    "hopper-medium walker2d-medium") ;;
  table1_halfcheetah) GROUPS_=("halfcheetah-medium-replay halfcheetah-medium-expert"
    "halfcheetah-random" "halfcheetah-medium") ;;
  table1_quadruped | table1_humanoid) t=${EXP#table1_}
    GROUPS_=("$t-medium-replay $t-medium-expert" "$t-random" "$t-medium") ;;
  critic_sensitivity) GROUPS_=("hopper-medium-replay hopper-medium-expert")
    VARIANTS=(l-mbop-e fqe-gamma-0.98 fqe-gamma-0.995 fqe-residual-0.2 fqe-residual-0.01
      fqe-no-warm-start) ;;
  extrinsic_beta) GROUPS_=("hopper-medium-replay hopper-medium-expert"
    "hopper-random walker2d-random walker2d-medium-expert walker2d-medium-replay")
    VARIANTS=(l-mbop-e l-mbop-e-paper-mix mbop-e mbop-e-paper-mix) ;;
  component_swap) GROUPS_=("hopper-medium-replay hopper-medium-expert" "walker2d-medium-expert")
    VARIANTS=(mbop l-mbop mbop-fqe mbop-bc-s mbop-bc-s-fqe l-mbop-value l-mbop-bc-za
      l-mbop-bc-za-value l-mbop-latent15 l-mbop-latent24 l-mbop-latent24-heads3) ;;
  # Any other experiment file can be kept and restored, not queued.
  *) [ -e "experiments/$EXP.toml" ] || { echo "no experiments/$EXP.toml" >&2; exit 2; }
    GROUPS_=() ;;
esac
# ONLY_VARIANTS="a b" in the environment runs only those variants of each pair (the cheap ones of
# every seed first, say).
if [ -n "${ONLY_VARIANTS:-}" ]; then read -r -a VARIANTS <<< "$ONLY_VARIANTS"; fi
read -r -a SEEDS_ <<< "${SEEDS:-0 1 2}"
for seed in "${SEEDS_[@]}"; do
  [[ $seed =~ ^[0-9]+$ ]] || { echo "SEEDS: '$seed' is not a training seed (0, 1, 2, ...)" >&2; exit 2; }
done
PAIRS=()
for group in ${GROUPS_[@]+"${GROUPS_[@]}"}; do
  for seed in "${SEEDS_[@]}"; do
    for ds in $group; do PAIRS+=("$ds:$seed"); done
  done
done

save() { # the results (`lmbope experiment keep`: finished, not stale, compact), then the table
  # over them (report.md, report.csv; report.rrd is ignored). One save at a time: the
  # destination is locked by `keep` itself.
  mkdir -p "$KEEP"
  "$BIN" experiment keep "experiments/$EXP.toml" --from "$OUT" --to "$KEEP"
}
case "${1:-}" in
  restore) "$BIN" experiment keep "experiments/$EXP.toml" --from "$KEEP" --to "$OUT" ;;
  save) save ;;
  run)
    [ ${#GROUPS_[@]} -gt 0 ] || { echo "$EXP has no queue order; run it with lmbope experiment run" >&2; exit 2; }
    # With the kernel's autogroup scheduling a process started in its own session (setsid,
    # nohup from another terminal) competes as a group with everything else, and its nice value
    # counts only inside the group: lower the group's own weight too, or the lanes take half of
    # the machine from a build.
    echo 19 > /proc/self/autogroup 2>/dev/null || true
    lane=${2:?lane}
    lanes=${3:-1}
    # The DMC tables read data made on this machine (runs/gen/, ignored): a machine without it
    # remakes it from the kept part first (`data generate --kept`), one lane at a time.
    case "$EXP" in
      table1_quadruped | table1_humanoid)
        task=${EXP#table1_}-walk
        mkdir -p runs/gen
        (
          flock 8
          if [ ! -e "runs/gen/$task/summary.json" ]; then
            echo "== $(date -u +%FT%TZ) remaking runs/gen/$task from experiments/results/generated/$task"
            nice -n 19 "$BIN" data generate --task "$task" --out "runs/gen/$task" \
              --kept "experiments/results/generated/$task"
          fi
        ) 8> "runs/gen/$task.lock"
        ;;
    esac
    # The lane's own share first, then the other lanes' pairs: a share whose cells are all
    # current (ONLY_VARIANTS of a part of the table, say) finishes at once, and its lane then
    # helps the others instead of idling. A pair runs under a lock (runs/$EXP.locks/), which a
    # lane that finds it held skips; a killed lane's lock goes with its process.
    order=()
    for i in "${!PAIRS[@]}"; do [ $((i % lanes)) -eq "$lane" ] && order+=("$i"); done
    for i in "${!PAIRS[@]}"; do [ $((i % lanes)) -eq "$lane" ] || order+=("$i"); done
    mkdir -p "$OUT.locks"
    for i in "${order[@]}"; do
      ds=${PAIRS[$i]%:*}
      seed=${PAIRS[$i]#*:}
      only=()
      for v in "${VARIANTS[@]}"; do only+=(--only "${ds}__${v}__seed${seed}"); done
      (
        flock -n 7 || { echo "== $(date -u +%FT%TZ) $ds seed $seed: another lane runs it"; exit 0; }
        echo "== $(date -u +%FT%TZ) $ds seed $seed"
        # A kept cell whose inputs the file (or a preset) has changed since is measured again:
        # the table is of the file as it is now (the kept copy is replaced at the save).
        nice -n 19 "$BIN" experiment run "experiments/$EXP.toml" --out "$OUT" \
          --cache runs/table1/cache --rerun-changed "${only[@]}"
        save
      ) 7> "$OUT.locks/$ds-seed$seed.lock"
    done
    ;;
  *)
    sed -n 2,14p "$0"
    exit 2
    ;;
esac
