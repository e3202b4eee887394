#!/usr/bin/env bash
# Dev tool: the SAC training loop's environment steps per second, lmbope beside
# Stable-Baselines3, on one task, one after the other (ROUNDS times, alternating), for the
# README's data-generation figures. Run it on an otherwise idle machine.
#
#   scripts/sac_speed_pair.sh TASK SB3_ENV [TOTAL] [WINDOW] [ROUNDS]
#   scripts/sac_speed_pair.sh quadruped-walk dm_control/quadruped-walk-v0
#
# Both: 1,000 uniform-random steps first, then one gradient step per environment step, batch
# 256, 2x256 networks, two threads (lmbope's learner_threads = 2; torch's 2 threads). lmbope's
# windows are its evaluation intervals (one 1-episode evaluation each, counted in its time);
# SB3's have none. Needs LMBOPE (default target/release/lmbope) and PEER_PY (default
# .venv-peer/bin/python, with the packages scripts/sb3_sac_speed.py names).
set -euo pipefail
cd "$(dirname "$0")/.."
task=${1:?task}
env_id=${2:?SB3 environment id}
total=${3:-6000}
window=${4:-2000}
rounds=${5:-2}
bin=${LMBOPE:-target/release/lmbope}
py=${PEER_PY:-.venv-peer/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cat > "$tmp/speed.toml" <<EOF
[sac]
learner_threads = 2
learning_starts = 1000
eval_episodes = 1
seed = 0
[generate]
size = 1000
seed = 0
EOF
# One JSON line per window of stdin's rows, without the first window (the random warm-up).
windows() { # impl round
  python3 -c '
import json, sys
rows = [json.loads(l) for l in sys.stdin if l.startswith("{")]
for row in rows[1:]:
    print(json.dumps({"impl": sys.argv[1], "task": sys.argv[2], "round": int(sys.argv[3]),
                      "step": row["step"], "steps_per_sec": round(row["steps_per_sec"], 1)}))
' "$1" "$task" "$2"
}
for r in $(seq 1 "$rounds"); do
  rm -rf "$tmp/gen"
  "$bin" data generate --task "$task" --out "$tmp/gen" --steps "$total" --eval-every "$window" \
    --config "$tmp/speed.toml" > /dev/null
  windows lmbope "$r" < "$tmp/gen/sac/eval.jsonl"
  OMP_NUM_THREADS=2 "$py" scripts/sb3_sac_speed.py "$total" "$window" 1000 "$env_id" |
    windows sb3 "$r"
done
