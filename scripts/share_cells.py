#!/usr/bin/env python3
"""Copies finished cells between two experiments' output folders where both grids hold the same
cell id (dev tool). The -E cells of experiments/extrinsic_beta.toml are the table's own
(the same datasets, extrinsic policies, configs and evaluation), so a cell measured in one
folder need not run again in the other:

    python3 scripts/share_cells.py runs/extrinsic_beta runs/table1 --file experiments/table1.toml

Only cells that the destination lacks are copied, their `cell.index` set to the destination
grid's; the copy's inputs are not changed. Whether they match the destination file is what
`lmbope experiment run` / `report` check (a cell that does not is refused, never scored), so
run one of them afterwards. Writes through a temporary name.
"""
import argparse, json, os, subprocess


def grid(lmbope, file):
    """Cell id -> index in the destination grid, as the runner numbers it
    (`lmbope experiment cells FILE --json`)."""
    out = subprocess.run([lmbope, "experiment", "cells", file, "--json"],
                         check=True, capture_output=True, text=True).stdout
    return {c["id"]: c["index"] for c in map(json.loads, out.splitlines())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src", help="output folder with finished cells")
    ap.add_argument("dst", help="output folder to copy them into")
    ap.add_argument("--file", required=True, help="the destination's experiment file")
    ap.add_argument("--only", default="", help="copy only cell ids containing this text")
    ap.add_argument("--lmbope", default=os.environ.get("LMBOPE", "target/debug/lmbope"),
                    help="the lmbope binary (default: $LMBOPE, else target/debug/lmbope)")
    a = ap.parse_args()
    ids = grid(a.lmbope, a.file)
    src = os.path.join(a.src, "cells")
    copied = 0
    for c in sorted(os.listdir(src)):
        p = os.path.join(src, c, "result.json")
        out = os.path.join(a.dst, "cells", c, "result.json")
        if c not in ids or a.only not in c or not os.path.exists(p) or os.path.exists(out):
            continue
        d = json.load(open(p))
        d["cell"]["index"] = ids[c]
        os.makedirs(os.path.dirname(out), exist_ok=True)
        tmp = f"{out}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            json.dump(d, f, indent=2)
        os.replace(tmp, out)
        print(f"copied {c}")
        copied += 1
    print(f"{copied} cells copied into {a.dst}")


if __name__ == "__main__":
    main()
