#!/usr/bin/env python3
"""Records reference traces from gymnasium (Hopper/HalfCheetah/Walker2d-v5) and dm_control
(humanoid/quadruped walk/run), and checks `lmbope task replay` against them.

Dev tool, not part of the product. Needs `gymnasium[mujoco]==1.2.3 mujoco==3.17.0
dm-control==1.0.50` (`make reference-venv` installs them into .venv-reference/).

  record: python scripts/parity_traces.py record --out tests/fixtures/parity --seed 0
  check:  python scripts/parity_traces.py check --bin target/debug/lmbope --seed 777
          (records fresh traces with another seed into a temp dir and replays each through
          the binary: traces the committed fixtures were not made from)

A trace file `TASK.json.gz` holds a list of traces; each trace is the replay input
({"qpos", "qvel", "actions"}) plus what the reference produced: "initial_obs" and "steps"
(one {"obs", "reward", "terminated", "truncated"} per applied action; a trace stops where the
episode ended).
"""
import argparse, gzip, json, os, struct, subprocess, sys, tempfile

import numpy as np

GYM = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5",
       "hopper-jump": "Hopper-v5"}
DMC = {"humanoid-walk": ("humanoid", "walk"), "humanoid-run": ("humanoid", "run"),
       "quadruped-walk": ("quadruped", "walk"), "quadruped-run": ("quadruped", "run")}
SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


def load_actor(path):
    """The SAC actor of shared/data's README, as a deterministic numpy policy tanh(mu(s))."""
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        blob = f.read()
    t = {}
    for k, v in header.items():
        if k == "__metadata__":
            continue
        a, b = v["data_offsets"]
        t[k] = np.frombuffer(blob[a:b], dtype=np.float32).reshape(v["shape"]).astype(np.float64)

    def act(obs):
        h = np.maximum(t["hidden.0.weight"] @ obs + t["hidden.0.bias"], 0)
        h = np.maximum(t["hidden.1.weight"] @ h + t["hidden.1.bias"], 0)
        return np.tanh(t["mean.weight"] @ h + t["mean.bias"])
    return act


def action_source(kind, rng, low, high, t, obs, actor):
    if kind == "uniform":
        return rng.uniform(low, high)
    if kind == "sine":
        phase = np.arange(len(low)) * 1.3
        return 0.8 * high * np.sin(2 * np.pi * t / 25.0 + phase)
    if kind == "expert":
        # Expert actions with a little noise, so the trace is not one any policy file fixes.
        a = actor(obs) + rng.normal(0, 0.05, size=len(low))
        return np.clip(a, low, high)
    if kind == "saturated":  # far outside the bounds: exercises the simulator's clamping
        return rng.choice([-3.0, 3.0], size=len(low)) * high
    raise ValueError(kind)


def gym_trace(task, kind, seed, n_steps):
    import gymnasium as gym
    import mujoco
    env = gym.make(GYM[task])
    env.reset(seed=seed)
    u = env.unwrapped
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    # The replay's own start: a fresh data block with this state (what reset did, too).
    mujoco.mj_resetData(u.model, u.data)
    u.set_state(qpos, qvel)
    obs = u._get_obs()
    actor = None
    if kind == "expert":
        actor = load_actor(os.path.join(SHARED, task.replace("-jump", ""), "policies", "sac-expert.safetensors"))
    rng = np.random.default_rng(seed + 1000)
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    trace = {"kind": kind, "seed": seed, "qpos": qpos.tolist(), "qvel": qvel.tolist(),
             "initial_obs": obs.tolist(), "actions": [], "steps": []}
    for t in range(n_steps):
        a = np.asarray(action_source(kind, rng, low, high, t, obs, actor), dtype=np.float64)
        obs, r, term, trunc, _ = env.step(a)
        if task == "hopper-jump":
            r = 0.5 * r + 0.5 * 10 * obs[0]
        trace["actions"].append(a.tolist())
        trace["steps"].append({"obs": obs.tolist(), "reward": float(r),
                               "terminated": bool(term), "truncated": bool(trunc)})
        if term or trunc:
            break
    return trace


def dmc_trace(task, kind, seed, n_steps):
    from dm_control import suite
    from dm_control.rl.control import flatten_observation
    domain, name = DMC[task]
    env = suite.load(domain, name, task_kwargs={"random": seed})
    env.reset()
    physics = env.physics
    qpos, qvel = physics.data.qpos.copy(), physics.data.qvel.copy()
    with physics.reset_context():
        physics.data.qpos[:] = qpos
        physics.data.qvel[:] = qvel
    flat = lambda: np.asarray(flatten_observation(env.task.get_observation(physics))["observations"], dtype=np.float64)
    obs = flat()
    spec = env.action_spec()
    low, high = spec.minimum.astype(np.float64), spec.maximum.astype(np.float64)
    rng = np.random.default_rng(seed + 1000)
    trace = {"kind": kind, "seed": seed, "qpos": qpos.tolist(), "qvel": qvel.tolist(),
             "initial_obs": obs.tolist(), "actions": [], "steps": []}
    for t in range(n_steps):
        a = np.asarray(action_source(kind, rng, low, high, t, obs, None), dtype=np.float64)
        ts = env.step(a)
        obs = flat()
        last = ts.last()
        trace["actions"].append(a.tolist())
        trace["steps"].append({"obs": obs.tolist(), "reward": float(ts.reward),
                               "terminated": bool(last and ts.discount == 0.0),
                               "truncated": bool(last and ts.discount != 0.0)})
        if last:
            break
    return trace


def plan(task):
    """(kind, steps) of the traces per task: at least 200 steps in all, episodes that
    terminate (hopper, walker), one that reaches the 1000-step limit (halfcheetah)."""
    if task in ("hopper", "walker2d", "hopper-jump"):
        kinds = [("uniform", 200), ("sine", 200), ("saturated", 100)]
        if os.path.exists(os.path.join(SHARED, task.replace("-jump", ""), "policies", "sac-expert.safetensors")):
            kinds.append(("expert", 300))
        return kinds
    if task == "halfcheetah":
        return [("uniform", 1000), ("sine", 150), ("saturated", 50)]
    return [("uniform", 150), ("sine", 100), ("saturated", 20)]


def record(out, seed, tasks):
    os.makedirs(out, exist_ok=True)
    for task in tasks:
        traces = []
        for i, (kind, n) in enumerate(plan(task)):
            make = gym_trace if task in GYM else dmc_trace
            traces.append(make(task, kind, seed + i, n))
        path = os.path.join(out, f"{task}.json.gz")
        with gzip.open(path + ".tmp", "wt") as f:
            json.dump(traces, f)
        os.replace(path + ".tmp", path)
        print(f"{task}: {len(traces)} traces, {sum(len(t['steps']) for t in traces)} steps -> {path}")


def close(a, b, rtol=1e-6, atol=1e-9):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= atol + rtol * np.maximum(np.abs(a), np.abs(b))))


def check(binary, seed, tasks):
    failed = 0
    with tempfile.TemporaryDirectory() as d:
        record(d, seed, tasks)
        for task in tasks:
            with gzip.open(os.path.join(d, f"{task}.json.gz"), "rt") as f:
                traces = json.load(f)
            for tr in traces:
                inp = os.path.join(d, "input.json")
                with open(inp, "w") as f:
                    json.dump({"qpos": tr["qpos"], "qvel": tr["qvel"], "actions": tr["actions"]}, f)
                res = subprocess.run([binary, "task", "replay", "--task", task, "--input", inp],
                                     capture_output=True, text=True)
                if res.returncode != 0:
                    print(f"FAIL {task} {tr['kind']}: {res.stderr.strip()}"); failed += 1; continue
                got = [json.loads(l) for l in res.stdout.splitlines()]
                bad = None
                if len(got) != len(tr["steps"]):
                    bad = f"{len(got)} steps, reference {len(tr['steps'])}"
                for t, (g, e) in enumerate(zip(got, tr["steps"])):
                    if bad:
                        break
                    if not close(g["obs"], e["obs"]) or not close(g["reward"], e["reward"]):
                        bad = f"step {t}: obs/reward differ (max |d obs| {np.max(np.abs(np.subtract(g['obs'], e['obs']))):.3g})"
                    elif g["terminated"] != e["terminated"] or g["truncated"] != e["truncated"]:
                        bad = f"step {t}: flags {g['terminated'], g['truncated']} vs {e['terminated'], e['truncated']}"
                print(f"{'FAIL' if bad else 'ok  '} {task:<15} {tr['kind']:<9} {len(tr['steps']):>5} steps" + (f": {bad}" if bad else ""))
                failed += bool(bad)
    print(f"check: {failed} failed")
    return failed


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record"); r.add_argument("--out", required=True); r.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("check"); c.add_argument("--bin", required=True); c.add_argument("--seed", type=int, default=777)
    for s in (r, c):
        s.add_argument("--tasks", default=",".join(list(GYM) + list(DMC)))
    a = p.parse_args()
    tasks = a.tasks.split(",")
    if a.cmd == "record":
        record(a.out, a.seed, tasks)
    else:
        sys.exit(1 if check(a.bin, a.seed, tasks) else 0)


if __name__ == "__main__":
    main()
