#!/usr/bin/env python3
"""The latent-size rule of the README's "Choosing the latent size", for one dataset (dev tool,
not part of the product or its tests). It trains the observation-space ensemble (`--algo mbop`)
and a latent model (`--algo l-mbop`) at each candidate size, with quick critics since only the
dynamics models are read, then reads each model's decoded one-step state MSE on the dataset's
held-out episodes from `lmbope model-report --json`. It takes the smallest size whose error is
within THRESHOLD x the ensemble's; where none is, the size with the lowest error. It reads no
score.

  python3 scripts/latent_rule.py --dataset runs/gen/quadruped-walk/lmbope/quadruped-walk-medium-v0 \\
      --out runs/latent_rule/quadruped-medium [--sizes 9 15 24] [--threshold 1.5] [--seed 0] \\
      [--task T] [--bin target/debug/lmbope] [--cache runs/table1/cache]

Each training run resumes where it stopped (`lmbope train` resumes a run directory that holds
the same run); a finished one is only read again. The choice, with every figure it rests on,
goes to OUT/choice.json (through a temporary name) and to stdout.
"""
import argparse, json, os, subprocess, sys

# Only the models are read: the critics get the least training the trainer accepts.
QUICK_CRITICS = """[bc]
max_epochs = 1

[value.fit]
max_epochs = 1

[fqe]
max_steps = 1000
"""


def fail(msg):
    sys.exit(f"latent_rule: {msg}")


def write_atomic(path, text):
    tmp = path + ".partial"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def train(args, algo, run, config_text):
    os.makedirs(args.out, exist_ok=True)
    config = os.path.join(args.out, os.path.basename(run) + ".toml")
    write_atomic(config, config_text)
    cmd = [args.bin, "train", "--algo", algo, "--out", run, "--config", config,
           "--seed", str(args.seed), "--quiet"]
    for d in args.dataset:
        cmd += ["--dataset", d]
    if args.task:
        cmd += ["--task", args.task]
    if args.cache:
        cmd += ["--cache", args.cache]
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    if subprocess.run(cmd).returncode != 0:
        fail(f"training {run} failed (its output is above); rerun to resume it")


def one_step_errors(args, runs):
    cmd = [args.bin, "model-report", *runs, "--task-episodes", "0", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        fail(f"`{' '.join(cmd)}` failed:\n{out.stderr}")
    try:
        reports = {r["run"]: r["report"]["state_mse"] for r in json.loads(out.stdout)}
    except (ValueError, KeyError, TypeError) as e:
        fail(f"model-report's JSON lacks run / report.state_mse ({e})")
    errors = {}
    for run in runs:
        mse = reports.get(run)
        if not mse:
            fail(f"model-report gave no state_mse for {run}")
        errors[run] = (mse[0], mse[-1])
    return errors


def choose(latents, threshold):
    """latents: [(size, h1, within)] sorted by size -> (chosen size, why)."""
    passing = [s for s, _, within in latents if within]
    if passing:
        return passing[0], f"the smallest size within {threshold}x the ensemble's error"
    best = min(latents, key=lambda x: x[1])[0]
    return best, f"no size within {threshold}x the ensemble's error: the lowest error"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", action="append", required=True,
                   help="dataset file or Minari folder; repeat to join several")
    p.add_argument("--out", required=True, help="folder of the selection runs and choice.json")
    p.add_argument("--sizes", type=int, nargs="+", default=[9, 15, 24])
    p.add_argument("--threshold", type=float, default=1.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--task", help="task, where the dataset's metadata names none")
    p.add_argument("--bin", default=os.environ.get("LMBOPE", "target/debug/lmbope"))
    p.add_argument("--cache", help="stage cache shared with other runs (runs/table1/cache)")
    args = p.parse_args()
    if any(s <= 0 for s in args.sizes):
        fail(f"--sizes: latent sizes are positive, got {args.sizes}")
    if not args.threshold > 0:
        fail(f"--threshold: a positive factor, got {args.threshold}")
    for d in args.dataset:
        if not os.path.exists(d):
            fail(f"--dataset: {d} does not exist")
    if not os.access(args.bin, os.X_OK):
        fail(f"--bin: {args.bin} is not an executable (build with `cargo build --workspace`)")
    # model-report reads the runs' datasets by the paths they were trained from.
    args.dataset = [os.path.abspath(d) for d in args.dataset]
    sizes = sorted(set(args.sizes))

    ensemble = os.path.join(args.out, "mbop")
    train(args, "mbop", ensemble, QUICK_CRITICS)
    latent_runs = {}
    for s in sizes:
        run = os.path.join(args.out, f"latent-{s}")
        train(args, "l-mbop", run, f"[latent]\nlatent_dim = {s}\n\n" + QUICK_CRITICS)
        latent_runs[s] = run

    errors = one_step_errors(args, [ensemble, *latent_runs.values()])
    ens_h1, ens_hh = errors[ensemble]
    # The threshold test once per size: the choice and choice.json read the same flag.
    within = {s: errors[r][0] <= args.threshold * ens_h1 for s, r in latent_runs.items()}
    chosen, why = choose([(s, errors[r][0], within[s]) for s, r in latent_runs.items()],
                         args.threshold)
    choice = {
        "dataset": args.dataset,
        "seed": args.seed,
        "threshold": args.threshold,
        "measure": "decoded state MSE on the held-out episodes, h = 1 (and h = last)",
        "ensemble": {"run": ensemble, "state_mse_h1": ens_h1, "state_mse_h_last": ens_hh},
        "latents": [{"latent_dim": s, "run": r, "state_mse_h1": errors[r][0],
                     "state_mse_h_last": errors[r][1], "ratio": errors[r][0] / ens_h1,
                     "within": within[s]}
                    for s, r in latent_runs.items()],
        "chosen": chosen,
        "why": why,
    }
    text = json.dumps(choice, indent=2) + "\n"
    write_atomic(os.path.join(args.out, "choice.json"), text)
    print(text, end="")


if __name__ == "__main__":
    main()
