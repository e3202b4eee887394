#!/usr/bin/env python3
"""Gives kept cells back their Rerun recordings (dev tool). A cell kept from a lost machine has
its result.json but no recording.rrd, so `lmbope experiment report` makes no tab for it. Run
the same file again into another folder with the stage cache (training nothing), then:

    python3 scripts/adopt_recordings.py runs/rerec/table1_halfcheetah runs/table1_halfcheetah

For every finished cell of SRC (result.json and recording.rrd) whose id DST holds without a
recording, the episode returns of the two results are compared exactly. Where every episode
is the same to the last digit, DST's folder is moved to DST.kept/<id> and SRC's folder takes
its place (its result's `summary.run` pointed at the new place); otherwise the cell is left
alone and named. Run `lmbope experiment report DST`
afterwards: it judges the adopted cells' inputs against DST's file as for any cell, and its
time sums are then the re-evaluation's for those cells.
"""
import argparse, json, os, sys


def returns(path):
    """Every episode's return of a result.json, in order."""
    with open(path) as f:
        r = json.load(f)
    return [e["episode_return"] for e in r["summary"]["episodes"]]


def point_run_at(result, old, new):
    """Makes a moved result's `summary.run` (its trained run's folder) name where the folder
    is now: the runner wrote the re-evaluation's path. Writes through a temporary name."""
    with open(result) as f:
        r = json.load(f)
    run = r["summary"]["run"]
    if run.startswith(old.rstrip("/") + "/"):
        r["summary"]["run"] = new.rstrip("/") + run[len(old.rstrip("/")):]
        tmp = f"{result}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            json.dump(r, f, indent=2)
        os.replace(tmp, result)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src", help="output folder of the re-evaluation")
    ap.add_argument("dst", help="output folder with kept cells lacking recording.rrd")
    ap.add_argument("--dry-run", action="store_true", help="compare only, move nothing")
    a = ap.parse_args()
    src, dst = os.path.join(a.src, "cells"), os.path.join(a.dst, "cells")
    kept = a.dst.rstrip("/") + ".kept"
    adopted, differ, waiting = [], [], 0
    for c in sorted(os.listdir(dst)):
        d = os.path.join(dst, c)
        if os.path.exists(os.path.join(d, "recording.rrd")) or not os.path.exists(
            os.path.join(d, "result.json")
        ):
            continue
        s = os.path.join(src, c)
        if not (
            os.path.exists(os.path.join(s, "result.json"))
            and os.path.exists(os.path.join(s, "recording.rrd"))
        ):
            waiting += 1
            continue
        old, new = returns(os.path.join(d, "result.json")), returns(os.path.join(s, "result.json"))
        if old != new:
            differ.append(c)
            print(f"{c}: returns differ, left alone\n  kept {old}\n  new  {new}", file=sys.stderr)
            continue
        if not a.dry_run:
            os.makedirs(kept, exist_ok=True)
            if os.path.exists(os.path.join(kept, c)):
                sys.exit(f"{os.path.join(kept, c)} exists: move it away first")
            os.rename(d, os.path.join(kept, c))
            os.rename(s, d)
            point_run_at(os.path.join(d, "result.json"), os.path.join(a.src, "cells", c), d)
        adopted.append(c)
        print(f"{'equal' if a.dry_run else 'adopted'} {c} ({len(new)} episodes)")
    print(
        f"{len(adopted)} cell(s) {'equal' if a.dry_run else 'adopted'}, {len(differ)} differ, "
        f"{waiting} still without a finished re-evaluation"
    )
    if differ:
        sys.exit(1)


if __name__ == "__main__":
    main()
