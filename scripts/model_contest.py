#!/usr/bin/env python3
"""The model part of the latent-model contest (docs/guide/contest.md), a dev tool, not part of
the product or its tests. It reads no score: every choice comes from held-out model error.

    python3 scripts/model_contest.py experiments/contest/models.toml --out runs/contest/models \\
        [--bin target/release/lmbope] [--only ROUND]

The contest file names the tuning datasets, a reference (the observation ensemble, `algo =
"mbop"`), the settings every run shares (`base`: quick critics, since only the models are
read, and the model budgets) and rounds of candidates. A round's candidates are laid over the
winner of the rounds before it (its config merged key by key), so the rounds go one knob at a
time in an order fixed in the file. Each (dataset, candidate) is `lmbope train` into
OUT/DATASET/ROUND-CANDIDATE (a killed run resumes there), then `lmbope model-report --json` on
the dataset's held-out episodes compares every run with the reference.

The rule, as the contest file fixes it (`[rule]`): a candidate's error on a dataset is its
decoded state MSE at h = `horizon` over the reference's; its criterion is the geometric mean
of that ratio over the datasets. The lowest criterion wins, except that a candidate listed
earlier in its round (the file lists the cheaper first) whose criterion is within `tolerance`
(a fraction) of the lowest wins over it. Everything the choice rests on, the stages' stops
included, goes to OUT/contest.json (through a temporary name) and to stdout.
"""
import argparse, json, math, os, subprocess, sys, tomllib


def fail(msg):
    sys.exit(f"model_contest: {msg}")


def write_atomic(path, text):
    tmp = path + ".partial"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def merge(base, over):
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    fail(f"cannot write {v!r} as a TOML value")


def toml_text(d, prefix=""):
    """A config dict as TOML: scalars first, then each table under its dotted name."""
    lines = [f"{k} = {toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            lines += ["", f"[{name}]", toml_text(v, name + ".")]
    return "\n".join(line for line in lines if line is not None)


def train(args, algo, run, config, datasets, seed):
    os.makedirs(os.path.dirname(run), exist_ok=True)
    path = run + ".toml"
    write_atomic(path, toml_text(config) + "\n")
    # The cache shares a stage between runs whose inputs to it agree (a round's candidate
    # that repeats the previous winner trains nothing).
    cmd = [args.bin, "train", "--algo", algo, "--out", run, "--config", path,
           "--seed", str(seed), "--quiet", "--cache", os.path.join(args.out, "cache")]
    for d in datasets:
        cmd += ["--dataset", d]
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    if subprocess.run(cmd).returncode != 0:
        fail(f"training {run} failed (its output is above); rerun to resume it")


def reports(args, runs):
    cmd = [args.bin, "model-report", *runs, "--task-episodes", "0", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        fail(f"`{' '.join(cmd)}` failed:\n{out.stderr}")
    try:
        return {r["run"]: r for r in json.loads(out.stdout)}
    except (ValueError, KeyError, TypeError) as e:
        fail(f"model-report's JSON lacks run ({e})")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("contest", help="the contest file (TOML)")
    p.add_argument("--out", required=True)
    p.add_argument("--bin", default=os.environ.get("LMBOPE", "target/release/lmbope"))
    p.add_argument("--only", help="stop after this round")
    args = p.parse_args()
    with open(args.contest, "rb") as f:
        c = tomllib.load(f)
    base_dir = os.path.dirname(os.path.abspath(args.contest))
    rule = c.get("rule", {})
    horizon, tolerance = int(rule.get("horizon", 10)), float(rule.get("tolerance", 0.05))
    seed = int(c.get("seed", 0))
    datasets = {d["name"]: [os.path.join(base_dir, x) for x in d["paths"]] for d in c["datasets"]}
    obs_dim = {d["name"]: int(d["obs_dim"]) for d in c["datasets"]}
    task_of = {d["name"]: d["task"] for d in c["datasets"]}
    for name, paths in datasets.items():
        for x in paths:
            if not os.path.exists(x):
                fail(f"{args.contest}: dataset '{name}': {x} does not exist")
    if not os.access(args.bin, os.X_OK):
        fail(f"--bin: {args.bin} is not an executable (cargo build --release -p lmbope-cli)")
    base = c.get("base", {})
    ref = c["reference"]
    # The latent size is a multiple of the observation size (`latent_scale`), so that one
    # candidate means the same on every task.
    winner = {"name": "start", "config": {}, "latent_scale": float(c.get("latent_scale", 1.0))}

    def sized(cfg, scale, ds):
        return merge(cfg, {"latent": {"latent_dim": max(1, round(scale * obs_dim[ds]))}})

    result = {"contest": args.contest, "seed": seed, "horizon": horizon,
              "tolerance": tolerance, "rounds": []}
    for rnd in c["rounds"]:
        rows = []
        for cand in rnd["candidates"]:
            cfg = merge(winner["config"], cand.get("config", {}))
            scale = float(cand.get("latent_scale", winner["latent_scale"]))
            rows.append({"name": cand["name"], "config": cfg, "latent_scale": scale,
                         "datasets": {}})
        for ds, paths in datasets.items():
            ref_run = os.path.join(args.out, ds, "reference")
            train(args, ref.get("algo", "mbop"), ref_run, merge(base, ref.get("config", {})),
                  paths, seed)
            runs = []
            for row in rows:
                run = os.path.join(args.out, ds, f"{rnd['name']}-{row['name']}")
                train(args, rnd.get("algo", "l-mbop"), run,
                      sized(merge(base, row["config"]), row["latent_scale"], ds), paths, seed)
                runs.append(run)
            rep = reports(args, [ref_run, *runs])
            ref_mse = rep[ref_run]["report"]["state_mse"][horizon - 1]
            for row, run in zip(rows, runs):
                r = rep[run]
                m = r["report"]
                row["datasets"][ds] = {
                    "run": run,
                    "state_mse": m["state_mse"],
                    "reward_mae": m["reward_mae"],
                    "disagreement_state": m.get("disagreement_state"),
                    "disagreement_obs": m.get("disagreement_obs"),
                    "reference_state_mse": rep[ref_run]["report"]["state_mse"],
                    "reference_disagreement_obs": rep[ref_run]["report"].get("disagreement_obs"),
                    "ratio": m["state_mse"][horizon - 1] / ref_mse,
                    "stages": r.get("stages"),
                    "reference_stages": rep[ref_run].get("stages"),
                }
        geo = lambda xs: math.exp(sum(math.log(x) for x in xs) / len(xs))

        def pick(names):
            for row in rows:
                row["criterion"] = geo([row["datasets"][n]["ratio"] for n in names])
            best = min(r["criterion"] for r in rows)
            return next(r for r in rows if r["criterion"] <= best * (1 + tolerance))

        entry = {"name": rnd["name"], "candidates": rows}
        if rnd.get("per_task"):
            # A last round may choose per task (the latent size): one winner per task.
            entry["chosen_per_task"] = {}
            for task in sorted(set(task_of.values())):
                names = [n for n in datasets if task_of[n] == task]
                ch = pick(names)
                entry["chosen_per_task"][task] = {
                    "name": ch["name"], "criterion": ch["criterion"],
                    "latent_dim": max(1, round(ch["latent_scale"] * obs_dim[names[0]])),
                    "criteria": {r["name"]: r["criterion"] for r in rows}}
            pick(list(datasets))
        else:
            chosen = pick(list(datasets))
            winner = {"name": chosen["name"], "config": chosen["config"],
                      "latent_scale": chosen["latent_scale"]}
            entry.update(chosen=chosen["name"], config=chosen["config"],
                         latent_scale=chosen["latent_scale"])
        result["rounds"].append(entry)
        text = json.dumps(result, indent=2) + "\n"
        write_atomic(os.path.join(args.out, "contest.json"), text)
        print(f"round {rnd['name']}: " + ", ".join(f"{r['name']} {r['criterion']:.3f}"
                                                  for r in rows), file=sys.stderr, flush=True)
        if args.only == rnd["name"]:
            break
    result["chosen_config"] = winner["config"]
    result["chosen_latent_scale"] = winner["latent_scale"]
    text = json.dumps(result, indent=2) + "\n"
    write_atomic(os.path.join(args.out, "contest.json"), text)
    print(text, end="")


if __name__ == "__main__":
    main()
