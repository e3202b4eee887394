#!/usr/bin/env python3
"""The sensitivity table over training seeds (dev tool): for trained runs that
`scripts/planning_sweep.sh` re-evaluated at other planning settings (RUN/sweep/SETTING/eval.json),
one row per setting with each run's score, their mean ± spread (std of the runs' means), ESS / N
and p_t. The default row is each run's own evaluation (RUN/../result.json of an experiment cell,
else RUN/eval/eval.json). With --keep FILE the per-run numbers are also written there as compact
JSON, so that the table outlives runs/. With --merge as well, the runs given are the kept runs
retrained on another machine (the same cells, in the same order: each run's default score must
reproduce the kept one), and their settings are added to the kept numbers instead of replacing
them.

    python3 scripts/sensitivity_table.py runs/table1/cells/hopper-medium-replay__l-mbop-e__seed{0,1,2}/run \
        --keep experiments/results/sensitivity/hopper-medium-replay__l-mbop-e.json
"""
import argparse, json, os, statistics, sys


def summary_of(run):
    cell = os.path.join(os.path.dirname(run.rstrip("/")), "result.json")
    if os.path.exists(cell):
        return json.load(open(cell))["summary"]
    return json.load(open(os.path.join(run, "eval", "eval.json")))


def row(summary):
    p = summary.get("planning") or {}
    return {
        "score": summary["mean_normalized_score"],
        "ess_fraction": p.get("mean_ess_fraction"),
        "p_t": p.get("mean_p_t"),
        "episodes": len(summary["episodes"]),
    }


def merged(keep, new_runs, new):
    """The kept table with the new runs' settings added under the kept runs' names. A new run
    stands for the kept run at its position, and must reproduce its default score (the same
    trained stages), else the merge is refused."""
    kept = json.load(open(keep))
    old_runs = kept["runs"]
    if len(old_runs) != len(new_runs):
        sys.exit(f"{keep}: keeps {len(old_runs)} runs, {len(new_runs)} given to merge")
    table = kept["settings"]
    for old, run in zip(old_runs, new_runs):
        was, now = table["default"][old]["score"], new["default"][run]["score"]
        if abs(was - now) > 0.05:
            sys.exit(f"{run}: default score {now:.2f}, but {keep} keeps {was:.2f} for {old}: "
                     "not the same trained run, refusing to merge")
    for setting, by_run in new.items():
        if setting == "default":
            continue
        for old, run in zip(old_runs, new_runs):
            if run in by_run:
                table.setdefault(setting, {})[old] = by_run[run]
    return old_runs, table


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--keep", help="write the numbers to this JSON file")
    ap.add_argument("--merge", action="store_true",
                    help="add to the numbers kept in --keep (the runs retrained elsewhere)")
    a = ap.parse_args()
    if a.merge and not (a.keep and os.path.exists(a.keep)):
        ap.error("--merge needs --keep FILE naming a kept table")
    table = {"default": {}}
    for run in a.runs:
        table["default"][run] = row(summary_of(run))
        sweep = os.path.join(run, "sweep")
        for setting in sorted(os.listdir(sweep)) if os.path.isdir(sweep) else []:
            f = os.path.join(sweep, setting, "eval.json")
            if os.path.exists(f):
                table.setdefault(setting, {})[run] = row(json.load(open(f)))
    runs = a.runs
    if a.merge:
        runs, table = merged(a.keep, a.runs, table)
    print("| setting | " + " / ".join(f"run {i}" for i in range(len(runs)))
          + " | mean ± spread | ESS / N | p_t |")
    print("|---|---|---|---|---|")
    for setting, by_run in table.items():
        scores = [by_run[r]["score"] if r in by_run else None for r in runs]
        done = [s for s in scores if s is not None]
        mean = statistics.fmean(done)
        spread = statistics.pstdev(done) if len(done) > 1 else 0.0
        ess = [v["ess_fraction"] for v in by_run.values() if v["ess_fraction"] is not None]
        pt = [v["p_t"] for v in by_run.values() if v["p_t"] is not None]
        cells = " / ".join("-" if s is None else f"{s:.1f}" for s in scores)
        # One run has no spread to show.
        summary = f"{mean:.1f} ± {spread:.1f}" if len(done) > 1 else f"{mean:.1f} (one run)"
        print(f"| {setting.replace('_', ' ')} | {cells} | {summary} | "
              f"{statistics.fmean(ess):.2f} | {statistics.fmean(pt):.2f} |" if ess and pt else
              f"| {setting.replace('_', ' ')} | {cells} | {summary} | - | - |")
    if a.keep:
        os.makedirs(os.path.dirname(a.keep) or ".", exist_ok=True)
        tmp = a.keep + ".tmp"
        with open(tmp, "w") as fh:
            json.dump({"runs": runs, "settings": table}, fh, separators=(",", ":"))
            fh.write("\n")
        os.replace(tmp, a.keep)
    return 0


if __name__ == "__main__":
    sys.exit(main())
