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
import argparse, json, os, tomllib


def grid(file):
    """Cell id -> index, in the runner's order: datasets x variants (algos, then [[variants]])
    x seeds (the shared files have no sweep)."""
    exp = tomllib.load(open(file, "rb"))
    if "sweep" in exp:
        raise SystemExit(f"{file}: a sweep's grid is not handled here")
    variants = list(exp.get("algos", [])) + [v["name"] for v in exp.get("variants", [])]
    ids, i = {}, 0
    for d in exp["datasets"]:
        for v in variants:
            for s in exp["seeds"]:
                ids[f"{d['name']}__{v}__seed{s}"] = i
                i += 1
    return ids


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src", help="output folder with finished cells")
    ap.add_argument("dst", help="output folder to copy them into")
    ap.add_argument("--file", required=True, help="the destination's experiment file")
    ap.add_argument("--only", default="", help="copy only cell ids containing this text")
    a = ap.parse_args()
    ids = grid(a.file)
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
