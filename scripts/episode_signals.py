#!/usr/bin/env python3
"""Per-episode planner signals of one cell's recording (dev tool, not part of the product or its
tests): for each episode its return, the bandit's p_t (the BC arm's probability) and the
effective sample size over the episode and at a few early steps, the reward summed up to those
steps, and how many steps saw an extrinsic rollout. A cell's `result.json` keeps only the
signals' mean over episodes (`step_stats`); a bimodal cell (some episodes at the expert's level,
others fallen early) shows here where the episodes part.

  .venv-rrd/bin/python scripts/episode_signals.py runs/EXP/cells/CELL/recording.rrd \\
      [--steps 0 10 20 40 100] [--json]

Reads the file with rerun-sdk 0.36.3 (`make rrd-venv`, the rerun crate's version): the entities
`/cells/CELL/{reward,ess,bandit/p_t,arm_return/ARM}/episode_K` on the `step` timeline.
"""
import argparse
import collections
import json
import math
import re
import sys

SIGNAL = re.compile(r"^/cells/(?P<cell>[^/]+)/(?P<name>.+)/episode_(?P<ep>\d+)$")


def read_signals(path):
    """{(cell, name, episode): {step: value}} for every per-episode scalar of the recording."""
    try:
        import rerun.experimental as rrx
    except ImportError:
        sys.exit("episode_signals.py: needs rerun-sdk 0.36.3 (make rrd-venv, then run it with "
                 ".venv-rrd/bin/python)")
    series = collections.defaultdict(dict)
    for chunk in rrx.RrdReader(path).stream().to_chunks():
        m = SIGNAL.match(chunk.entity_path)
        if not m:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        scalar = [n for n in names if "scalar" in n.lower()]
        if "step" not in names or not scalar:
            continue
        key = (m["cell"], m["name"], int(m["ep"]))
        for step, v in zip(batch.column("step").to_pylist(), batch.column(scalar[0]).to_pylist()):
            series[key][step] = v[0] if isinstance(v, list) else v
    return series


def mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("--steps", type=int, nargs="+", default=[0, 10, 20, 40, 100],
                    help="steps at which p_t, ESS and the summed reward are shown")
    ap.add_argument("--json", action="store_true", help="one JSON document instead of a table")
    a = ap.parse_args()
    series = read_signals(a.recording)
    if not series:
        sys.exit(f"{a.recording}: no per-episode signals (/cells/CELL/NAME/episode_K) in it")
    cells = sorted({c for c, _, _ in series})
    rows = []
    for cell in cells:
        episodes = sorted({e for c, _, e in series if c == cell})
        arms = sorted({n.split("/", 1)[1] for c, n, _ in series
                       if c == cell and n.startswith("arm_return/") and n != "arm_return/bc"})
        for ep in episodes:
            get = lambda name: series.get((cell, name, ep), {})
            reward, p_t, ess = get("reward"), get("bandit/p_t"), get("ess")
            running, cum = 0.0, {}
            for s in sorted(reward):
                running += reward[s]
                cum[s] = running
            rows.append({
                "cell": cell,
                "episode": ep,
                "steps": len(reward),
                "return": running,
                "mean_p_t": mean(p_t.values()),
                "mean_ess": mean(ess.values()),
                "p_t_at": {s: p_t.get(s) for s in a.steps},
                "ess_at": {s: ess.get(s) for s in a.steps},
                "reward_to": {s: cum.get(s) for s in a.steps},
                "extrinsic_steps": {arm: len(get(f"arm_return/{arm}")) for arm in arms},
            })
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    f = lambda x, d=2: "-" if x is None else f"{x:.{d}f}"
    for cell in cells:
        print(f"# {cell}")
        head = ["ep", "steps", "return", "p_t", "ESS"] + [f"p_t@{s}" for s in a.steps] \
            + [f"ESS@{s}" for s in a.steps] + [f"R<={s}" for s in a.steps] + ["extrinsic steps"]
        print(" | ".join(head))
        for r in (r for r in rows if r["cell"] == cell):
            cols = [str(r["episode"]), str(r["steps"]), f(r["return"], 1), f(r["mean_p_t"]),
                    f(r["mean_ess"], 1)] + [f(r["p_t_at"][s]) for s in a.steps] \
                + [f(r["ess_at"][s], 1) for s in a.steps] \
                + [f(r["reward_to"][s], 1) for s in a.steps] \
                + [", ".join(f"{k} {v}" for k, v in r["extrinsic_steps"].items()) or "-"]
            print(" | ".join(cols))


if __name__ == "__main__":
    main()
