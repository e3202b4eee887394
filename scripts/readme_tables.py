#!/usr/bin/env python3
"""Rewrites the README's tables that are made from kept results (dev tool, not part of the
product or its tests). Each table stands between its markers, and only that text is replaced:

  <!-- table1-20: experiments/results -->   ...   <!-- end -->
      Table I in the paper's 20 rows (5 tasks x 4 qualities) beside the paper's numbers, from
      experiments/results/{table1,table1_halfcheetah,table1_quadruped,table1_humanoid}/report.csv, with a column of
      the paper's claims that each row supports so far. A latent cell the files lack yet is taken
      from the record experiments/results/latent9_rows (the presets' latent of 9), marked ‡.
  <!-- claims tally: experiments/results -->   ...   <!-- end -->
      For each of those claims, the rows where it holds (yes, mean), fails and is not yet measured.
  <!-- component-swap table: experiments/results/component_swap -->   ...   <!-- end -->
      The component-swap table (issue 13, item 7).
  <!-- extrinsic-beta table: experiments/results/extrinsic_beta -->   ...   <!-- end -->
  <!-- critic-sensitivity table: experiments/results/critic_sensitivity -->   ...   <!-- end -->
      The -E planners with the extrinsic arm unmixed and with the paper's mix.

    python3 scripts/readme_tables.py            # rewrites README.md in place
    python3 scripts/readme_tables.py --print    # prints the tables instead
"""
import argparse, collections, csv, functools, glob, json, os, re, sys

RESULTS = "experiments/results"
# Our column order; the paper prints BC, MBOP, MOPP, L-MBOP-E, MBOP-E, L-MBOP.
VARIANTS = ["bc", "mbop", "mopp", "l-mbop", "mbop-e", "l-mbop-e"]
QUALITIES = ["random", "medium", "medium-replay", "medium-expert"]
TASKS = ["halfcheetah", "walker2d", "hopper", "humanoid", "quadruped"]
# The paper's Table I (seed/L-MBOP-E-paper.txt), in its own column order:
# BC, MBOP, MOPP, L-MBOP-E, MBOP-E, L-MBOP (None: "-").
PAPER = {
    ("random", "halfcheetah"): (0.0, 6.3, 9.4, 21.2, 20.1, 9.3),
    ("random", "walker2d"): (0.1, 8.1, 6.3, 23.7, 19.2, 8.0),
    ("random", "hopper"): (0.8, 10.8, 13.7, 20.2, 18.8, 11.3),
    ("random", "humanoid"): (0.0, 0.3, None, 5.1, 4.9, 0.4),
    ("random", "quadruped"): (0.1, 4.0, None, 11.8, 11.1, 3.8),
    ("medium", "halfcheetah"): (38.9, 44.6, 44.7, 56.2, 48.6, 55.2),
    ("medium", "walker2d"): (60.6, 41.0, 80.7, 84.7, 82.1, 85.6),
    ("medium", "hopper"): (40.9, 48.8, 31.8, 63.8, 51.1, 55.3),
    ("medium", "humanoid"): (12.1, 14.9, None, 21.5, 20.1, 15.2),
    ("medium", "quadruped"): (21.7, 28.0, None, 35.5, 33.7, 30.2),
    ("medium-replay", "halfcheetah"): (27.7, 42.3, 43.1, 46.8, 43.4, 43.9),
    ("medium-replay", "walker2d"): (17.7, 9.7, 18.5, 35.6, 32.1, 28.5),
    ("medium-replay", "hopper"): (13.5, 12.4, 32.3, 42.7, 35.2, 30.6),
    ("medium-replay", "humanoid"): (10.8, 15.3, None, 19.0, 16.7, 15.5),
    ("medium-replay", "quadruped"): (16.6, 21.5, None, 29.4, 29.1, 21.1),
    ("medium-expert", "halfcheetah"): (57.2, 105.9, 106.2, 91.6, 92.1, 94.3),
    ("medium-expert", "walker2d"): (79.7, 70.2, 92.9, 112.1, 94.1, 110.7),
    ("medium-expert", "hopper"): (50.4, 55.1, 95.4, 96.7, 96.5, 97.1),
    ("medium-expert", "humanoid"): (14.9, 19.6, None, 32.8, 30.4, 19.9),
    ("medium-expert", "quadruped"): (87.7, 90.1, None, 91.2, 90.9, 89.9),
}
PAPER_ORDER = ["bc", "mbop", "mopp", "l-mbop-e", "mbop-e", "l-mbop"]


def groups(exp):
    """(dataset, variant) -> the report.csv row of experiments/results/EXP, if kept."""
    path = os.path.join(RESULTS, exp, "report.csv")
    if not os.path.exists(path):
        return {}
    return {(r["dataset"], r["variant"]): r for r in csv.DictReader(open(path))}


def per_seed(exp, value=lambda r: r["summary"]["mean_normalized_score"]):
    """(dataset, variant) -> {seed: value(result)} of the kept cells (default: the mean
    normalised score)."""
    out = collections.defaultdict(dict)
    for f in glob.glob(os.path.join(RESULTS, exp, "cells", "*", "result.json")):
        r = json.load(open(f))
        c = r["cell"]
        out[(c["dataset"], c["variant"])][c["seed"]] = value(r)
    return out


def seeds_text(got, r):
    """Seeds 0 / 1 / 2 of one (dataset, variant) ("-" where one is missing), then " = mean ±
    spread" from its report.csv row `r` when that holds two or more seeds."""
    txt = " / ".join(f"{got[k]:.1f}" if k in got else "-" for k in range(3))
    if r and int(r["seeds"]) > 1:
        txt += f" = {float(r['score_mean']):.1f} ± {float(r['score_spread']):.1f}"
    return txt


def compare(a, b):
    """a > b? 'yes' beyond both spreads over seeds (both with 2+ seeds), 'mean' by the means
    only, 'no' otherwise (a tie at the table's one decimal too: the reader sees equal means);
    None where a cell is missing."""
    if a is None or b is None:
        return None
    if round(a["mean"], 1) <= round(b["mean"], 1):
        return "no"
    if a["seeds"] >= 2 and b["seeds"] >= 2 and a["mean"] - b["mean"] > max(a["spread"], b["spread"]):
        return "yes"
    return "mean"


def summary_of(r, **extra):
    """A report.csv row as the table reads it."""
    return {
        "mean": float(r["score_mean"]),
        "spread": float(r["score_spread"]),
        "seeds": int(r["seeds"]),
        "ess": float(r["ess_fraction"]) if r["ess_fraction"] else None,
        **extra,
    }


CLAIMS = {
    "a": "L-MBOP-E > the best of BC, MBOP and MOPP (Table I)",
    "b": "L-MBOP > MBOP (V-B: the latent model helps)",
    "c": "L-MBOP-E > L-MBOP (V-B: the extrinsic policy helps)",
    "d": "L-MBOP-E > MBOP-E (V-B: the latent model helps the extrinsic arm too)",
}


@functools.cache
def table1_cells():
    """[(quality, task, {variant: summary or None}, {claim: verdict or None})] over the 20 rows
    (read once: Table I and the claims tally both show them; neither changes them)."""
    rows = {}
    for exp in ["table1", "table1_halfcheetah", "table1_quadruped", "table1_humanoid"]:
        for (ds, v), r in groups(exp).items():
            rows[(ds, v)] = summary_of(r)
    # The latent rows at the presets' latent of 9 (experiments/latent9_rows.toml, a record): shown,
    # marked, where the table's file (now at the rule's latent) has no such cell yet.
    for k, r in groups("latent9_rows").items():
        rows.setdefault(k, summary_of(r, record=True))
    out = []
    for q in QUALITIES:
        for t in TASKS:
            # The DMC files name their datasets by the short task (quadruped-random).
            names = [f"{t}-{q}", f"{t}-walk-{q}", f"{t}-run-{q}"]
            cell = {}
            for v in VARIANTS:
                cell[v] = next((rows[(n, v)] for n in names if (n, v) in rows), None)
            best_base = max(
                (cell[v] for v in ["bc", "mbop", "mopp"] if cell[v] is not None),
                key=lambda c: c["mean"],
                default=None,
            )
            complete = all(cell[v] is not None for v in ["bc", "mbop", "mopp"])
            claims = {
                "a": compare(cell["l-mbop-e"], best_base if complete else None),
                "b": compare(cell["l-mbop"], cell["mbop"]),
                "c": compare(cell["l-mbop-e"], cell["l-mbop"]),
                "d": compare(cell["l-mbop-e"], cell["mbop-e"]),
            }
            out.append((q, t, cell, claims))
    return out


def table1_20():
    out = [
        "| dataset | task | BC | MBOP | MOPP | L-MBOP | MBOP-E | L-MBOP-E | the paper: BC / MBOP / "
        "MOPP / L-MBOP / MBOP-E / L-MBOP-E | claims (a) (b) (c) (d) |",
        "|---" * 10 + "|",
    ]
    sym = {"yes": "yes", "mean": "mean", "no": "no", None: "-"}
    for q, t, cell, claims in table1_cells():
        texts = []
        for v in VARIANTS:
            c = cell[v]
            if c is None:
                texts.append("-")
                continue
            s = f"{c['mean']:.1f}"
            s += f" ± {c['spread']:.1f}" if c["seeds"] >= 2 else " (1 seed)"
            if c["seeds"] == 2:
                s += " (2 seeds)"
            if c["ess"] is not None:
                s += f" [{c['ess']:.2f}]"
            if c.get("record"):
                s += " ‡"
            texts.append(s)
        paper = dict(zip(PAPER_ORDER, PAPER[(q, t)]))
        ptext = " / ".join("-" if paper[v] is None else f"{paper[v]:.1f}" for v in VARIANTS)
        verdicts = " ".join(sym[claims[k]] for k in "abcd")
        out.append(f"| {q} | {t} | " + " | ".join(texts) + f" | {ptext} | {verdicts} |")
    return "\n".join(out)


def claims_tally():
    """Per claim of Table I's last column: on how many of the 20 rows it holds beyond the
    spreads, by the means only, or not, and on which rows; rows still missing a cell are only
    counted."""
    rows = table1_cells()
    out = [
        "| claim | yes (beyond both spreads) | mean (by the means only) | no | not yet measured |",
        "|---|---|---|---|---|",
    ]
    for k, text in CLAIMS.items():
        by = collections.defaultdict(list)
        for q, t, _, claims in rows:
            by[claims[k]].append(f"{t}-{q}")
        cells = []
        for verdict in ["yes", "mean", "no", None]:
            names = by[verdict]
            cells.append(f"{len(names)}" + (f": {', '.join(names)}" if names and verdict else ""))
        out.append(f"| ({k}) {text} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def component_swap():
    root = os.path.join(RESULTS, "component_swap")
    by = groups("component_swap")
    seeds = per_seed("component_swap")
    parts = {
        "mbop": ("observations", "(s, a_prev)", "truncated return"),
        "mbop-bc-s": ("observations", "s", "truncated return"),
        "mbop-fqe": ("observations", "(s, a_prev)", "FQE"),
        "mbop-bc-s-fqe": ("observations", "s", "FQE"),
        "l-mbop-bc-za-value": ("latent", "(z, a_prev)", "truncated return"),
        "l-mbop-value": ("latent", "z", "truncated return"),
        "l-mbop-bc-za": ("latent", "(z, a_prev)", "FQE"),
        "l-mbop": ("latent", "z", "FQE"),
        "l-mbop-latent15": ("latent 15", "z", "FQE"),
        "l-mbop-latent24": ("latent 24", "z", "FQE"),
        "l-mbop-latent24-heads3": ("latent 24, 3 heads", "z", "FQE"),
    }
    out = [
        "| variant | model | BC reads | critic | hopper-medium-replay | hopper-medium-expert "
        "| walker2d-medium-expert |",
        "|---|---|---|---|---|---|---|",
    ]
    for v, (m, b, c) in parts.items():
        cells = []
        for d in ["hopper-medium-replay", "hopper-medium-expert", "walker2d-medium-expert"]:
            r = by.get((d, v))
            if not r:
                cells.append("-")
                continue
            s = seeds_text(seeds[(d, v)], r) + f" (ESS/N {float(r['ess_fraction']):.2f})"
            cells.append(s)
        out.append(f"| {v} | {m} | {b} | {c} | " + " | ".join(cells) + " |")
    assert os.path.isdir(root), root
    return "\n".join(out)


def extrinsic_beta():
    """The -E planners with the extrinsic arm unmixed (their presets) and with the paper's mix
    (the -paper-mix variants), per dataset: seeds, mean ± spread, [ESS/N; p_t per seed]."""
    by = groups("extrinsic_beta")
    seeds = per_seed("extrinsic_beta")
    p_t = per_seed("extrinsic_beta", lambda r: (r["summary"].get("planning") or {}).get("mean_p_t"))
    alone = {
        "hopper-random": "sac-low, 16.9", "hopper-medium-replay": "sac-low, 16.9",
        "hopper-medium-expert": "sac-medium, 31.9", "walker2d-random": "sac-medium, 23.1",
        "walker2d-medium-replay": "sac-medium, 23.1",
        "walker2d-medium-expert": "sac-medium-expert, 39.3",
    }
    variants = ["l-mbop-e-paper-mix", "l-mbop-e", "mbop-e-paper-mix", "mbop-e"]
    out = [
        "| dataset (extrinsic policy, alone) | L-MBOP-E, paper mix | L-MBOP-E, extrinsic arm unmixed "
        "(the preset) | MBOP-E, paper mix | MBOP-E, extrinsic arm unmixed (the preset) |",
        "|---|---|---|---|---|",
    ]
    for d, a in alone.items():
        cells = []
        for v in variants:
            r = by.get((d, v))
            if not r:
                cells.append("-")
                continue
            txt = seeds_text(seeds[(d, v)], r)
            pts = " / ".join(
                f"{p_t[(d, v)][k]:.2f}" for k in range(3) if p_t[(d, v)].get(k) is not None
            )
            txt += f" [{float(r['ess_fraction']):.2f}; {pts}]"
            cells.append(txt)
        out.append(f"| {d} ({a}) | " + " | ".join(cells) + " |")
    return "\n".join(out)


def critic_sensitivity():
    """L-MBOP-E with one FQE setting changed, per dataset: seeds 0 / 1 / 2 ("-" not run yet),
    mean ± spread, [ESS/N; mean p_t]; the default row is the experiment's own l-mbop-e cells
    (retrained beside the variants, so they share the variants' latent model and BC)."""
    by = groups("critic_sensitivity")
    seeds = per_seed("critic_sensitivity")
    p_t = per_seed("critic_sensitivity",
                   lambda r: (r["summary"].get("planning") or {}).get("mean_p_t"))
    rows = {
        "l-mbop-e": "default (gamma 0.99, residual 0.05: 15,000 steps at tau 0.02, 2,000-step warm start)",
        "fqe-gamma-0.98": "gamma 0.98 (horizon 50; 7,500 steps)",
        "fqe-gamma-0.995": "gamma 0.995 (horizon 200; 30,000 steps)",
        "fqe-residual-0.2": "residual 0.2 (8,000 steps)",
        "fqe-residual-0.01": "residual 0.01 (23,000 steps)",
        "fqe-no-warm-start": "no Monte-Carlo warm start",
    }
    datasets = ["hopper-medium-replay", "hopper-medium-expert"]
    out = ["| FQE setting (Q_b and Q_c) | medium-replay (sac-low) | medium-expert (sac-medium) |",
           "|---|---|---|"]
    for v, label in rows.items():
        cells = []
        for d in datasets:
            got = seeds.get((d, v), {})
            if not got:
                cells.append("-")
                continue
            r = by.get((d, v))
            txt = seeds_text(got, r)
            pts = [x for x in p_t[(d, v)].values() if x is not None]
            ess = f"{float(r['ess_fraction']):.2f}; " if r else ""
            txt += f" [{ess}{sum(pts) / len(pts):.2f}]" if pts else ""
            cells.append(txt)
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(out)


TABLES = {
    "<!-- table1-20: experiments/results -->": table1_20,
    "<!-- claims tally: experiments/results -->": claims_tally,
    "<!-- component-swap table: experiments/results/component_swap -->": component_swap,
    "<!-- extrinsic-beta table: experiments/results/extrinsic_beta -->": extrinsic_beta,
    "<!-- critic-sensitivity table: experiments/results/critic_sensitivity -->": critic_sensitivity,
}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--print", action="store_true", help="print the tables, leave README.md")
    a = p.parse_args()
    if a.print:
        for marker, make in TABLES.items():
            print(marker + "\n" + make() + "\n")
        return 0
    text = open("README.md").read()
    for marker, make in TABLES.items():
        pattern = re.escape(marker) + r"\n.*?<!-- end -->"
        if not re.search(pattern, text, flags=re.S):
            print(f"README.md has no '{marker} ... <!-- end -->' block", file=sys.stderr)
            return 2
        block = marker + "\n" + make() + "\n<!-- end -->"
        text = re.sub(pattern, lambda m: block, text, count=1, flags=re.S)
    tmp = "README.md.tmp"
    open(tmp, "w").write(text)
    os.replace(tmp, "README.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
