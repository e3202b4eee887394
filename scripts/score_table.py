#!/usr/bin/env python3
"""Markdown table of normalised scores from OUT/<quality>/<algo>/seed<k>/eval/eval.json:
mean over seeds of each seed's mean score, +- the std over seeds (over episodes when one seed)."""
import json, pathlib, statistics, sys

out = pathlib.Path(sys.argv[1])
algos = ["bc", "mbop", "mopp", "l-mbop", "mbop-e", "l-mbop-e"]
rows = {}
for f in sorted(out.glob("*/*/seed*/eval/eval.json")):
    q, algo = f.parts[-5], f.parts[-4]
    rows.setdefault(q, {}).setdefault(algo, []).append(json.load(open(f)))
print("| dataset | " + " | ".join(algos) + " |")
print("|---" * (len(algos) + 1) + "|")
for q in ["random", "medium", "medium-replay", "medium-expert", "expert"]:
    if q not in rows:
        continue
    cells = []
    for a in algos:
        runs = rows[q].get(a, [])
        if not runs:
            cells.append("-")
            continue
        means = [r["mean_normalized_score"] for r in runs]
        if len(runs) > 1:
            spread = statistics.pstdev(means)
        else:
            spread = runs[0]["std_normalized_score"]
        eps = sum(len(r["episodes"]) for r in runs)
        cells.append(f"{statistics.mean(means):.1f} ± {spread:.1f} ({len(runs)}x{eps // len(runs)})")
    print(f"| hopper-{q} | " + " | ".join(cells) + " |")
