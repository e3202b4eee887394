#!/usr/bin/env bash
# Dev tool: every model stage's training samples per second, lmbope beside PyTorch, in one run
# on one file (issue's goal: lmbope at least 1.5x PyTorch on every stage). lmbope trains on one
# thread; PyTorch runs at 1 and at 2 threads. Prints one JSON line per stage with both figures.
#
#   scripts/bench_train_pair.sh [DATASET] [EPOCHS] [FQE_STEPS]
#
# Needs LMBOPE (default target/release/lmbope) and TORCH_PY (default .venv-torch/bin/python,
# with torch==2.5.1 and h5py). Run it on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "$0")/.."
ds=${1:-experiments/demo_data/hopper-medium-replay-15k.hdf5}
epochs=${2:-3}
fqe=${3:-2000}
bin=${LMBOPE:-target/release/lmbope}
py=${TORCH_PY:-.venv-torch/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$bin" bench train --dataset "$ds" --epochs "$epochs" --fqe-steps "$fqe" --json > "$tmp/lmbope.json"
for t in 1 2; do
  OMP_NUM_THREADS=$t "$py" scripts/bench_train_torch.py "$ds" --epochs "$epochs" \
    --fqe-steps "$fqe" --threads "$t" > "$tmp/torch$t.json"
done
python3 - "$tmp" <<'PY'
import json, sys
d = sys.argv[1]
ours = json.load(open(f"{d}/lmbope.json"))
peers = {t: json.load(open(f"{d}/torch{t}.json")) for t in (1, 2)}
key = lambda s: (s["stage"], s["heads"], s["bootstrap"])
for s in ours["stages"]:
    row = {"stage": s["stage"], "heads": s["heads"], "bootstrap": s["bootstrap"],
           "dataset": ours["dataset"], "lmbope_samples_per_sec": round(s["samples_per_sec"])}
    for t, p in peers.items():
        m = {key(x): x for x in p["stages"]}.get(key(s))
        if m:
            row[f"torch{t}_samples_per_sec"] = round(m["samples_per_sec"])
            row[f"ratio_to_torch{t}"] = round(s["samples_per_sec"] / m["samples_per_sec"], 2)
    print(json.dumps(row))
PY
