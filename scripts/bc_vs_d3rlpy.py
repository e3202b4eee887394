#!/usr/bin/env python3
"""Our BC beside d3rlpy's BC on the same D4RL-layout file, both scored in gymnasium's Hopper-v5
(or Walker2d-v5 / HalfCheetah-v5) over the same episode seeds. A dev tool, not part of the
product or its tests.

A Minari folder that `lmbope data generate` made for a DeepMind Control task (its metadata
names the task, e.g. quadruped-walk) is read too: d3rlpy's BC is then scored in dm_control's
own suite (task_kwargs random = the episode seed, observations flattened as
`flatten_observation` does, the order our task uses) and normalised with the folder's
ref_min_score / ref_max_score, as our cells are. Episode seeds do not give the same starts in
the two simulators there, so compare means over episodes and seeds, not episode by episode.

    python -m venv .venv-peer && .venv-peer/bin/pip install d3rlpy==2.8.1 torch==2.5.1 h5py
    .venv-peer/bin/python scripts/bc_vs_d3rlpy.py ../shared/data/hopper/medium-expert.hdf5 \
        --ours runs/bc/medium-expert/default --episodes 10
    # DMC (also: pip install mujoco==3.17.0 dm-control==1.0.50 safetensors)
    .venv-peer/bin/python scripts/bc_vs_d3rlpy.py \
        runs/gen/quadruped-walk/lmbope/quadruped-walk-medium-expert-v0 \
        --ours runs/bc/quadruped-me --episodes 30 --ours-in-dmc

d3rlpy runs with its defaults (deterministic policy, MSE, 2x256 MLP, Adam 1e-3, batch 100)
for --steps gradient steps (20,000 as in the issue that asked for this); ours is `lmbope
train --algo bc` (its config from --config) then `lmbope eval --episodes N`, whose scores
come from our MuJoCo task on the same seeds 1000, 1001, ... Prints one JSON line.
"""
import argparse, json, os, pathlib, subprocess, sys

import h5py
import numpy as np

os.environ.setdefault("MUJOCO_GL", "disable")  # dm_control's suite: nothing here draws

D4RL = {"hopper": (-20.272305, 3234.3), "walker2d": (1.629008, 4592.3),
        "halfcheetah": (-280.178953, 12135.0)}
ENV = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}


def minari_reference(folder):
    """(task, R_min, R_max) from a Minari folder's metadata."""
    meta = json.loads((folder / "data" / "metadata.json").read_text())
    return meta["lmbope_task"], meta["ref_min_score"], meta["ref_max_score"]


def minari_rows(folder):
    """(task, R_min, R_max, obs, act, rew, term, tout) of a Minari folder: each episode's
    observations lose their last row (the state after the last action)."""
    obs, act, rew, term, tout = [], [], [], [], []
    with h5py.File(folder / "data" / "main_data.hdf5", "r") as f:
        for name in sorted(f, key=lambda n: int(n.split("_")[-1])):
            e = f[name]
            n = len(e["actions"])
            obs.append(e["observations"][:n])
            act.append(e["actions"][:])
            rew.append(e["rewards"][:])
            te, tr = e["terminations"][:].astype(bool), e["truncations"][:].astype(bool)
            tr[-1] = tr[-1] or not te[-1]  # the last row ends the episode
            term.append(te)
            tout.append(tr)
    cat = np.concatenate
    return (*minari_reference(folder), cat(obs), cat(act), cat(rew), cat(term), cat(tout))


def dmc_scores(policy, task, lo, hi, episodes):
    from dm_control import suite
    from dm_control.rl.control import flatten_observation
    domain, name = task.split("-")
    scores = []
    for i in range(episodes):
        env = suite.load(domain, name, task_kwargs={"random": 1000 + i})
        ts = env.reset()
        ret = 0.0
        while not ts.last():
            o = np.asarray(flatten_observation(ts.observation)["observations"], np.float32)
            ts = env.step(policy(o))
            ret += ts.reward
        scores.append(100 * (ret - lo) / (hi - lo))
    return scores


def d3rlpy_bc(path, task, steps, episodes, seed, standardize=False):
    import d3rlpy
    if path.is_dir():
        task, lo, hi, obs, act, rew, term, tout = minari_rows(path)
    else:
        with h5py.File(path, "r") as f:
            obs, act = f["observations"][:], f["actions"][:]
            rew, term, tout = f["rewards"][:], f["terminals"][:], f["timeouts"][:]
        tout = tout.copy()
        tout[-1] = tout[-1] or not term[-1]  # the last row ends an episode
    ds = d3rlpy.dataset.MDPDataset(obs, act, rew, term, timeouts=tout)
    d3rlpy.seed(seed)
    # d3rlpy reads raw observations by default; `standardize` gives it ours (per-column mean
    # and std of the data), to tell whether that difference matters.
    scaler = d3rlpy.preprocessing.StandardObservationScaler() if standardize else None
    bc = d3rlpy.algos.BCConfig(observation_scaler=scaler).create(device="cpu:0")
    bc.fit(ds, n_steps=steps, n_steps_per_epoch=steps, show_progress=False,
           logger_adapter=d3rlpy.logging.NoopAdapterFactory())
    if path.is_dir():
        return dmc_scores(lambda o: bc.predict(o[None])[0], task, lo, hi, episodes)
    import gymnasium as gym
    env = gym.make(ENV[task])
    lo, hi = D4RL[task]
    scores = []
    for i in range(episodes):
        o, _ = env.reset(seed=1000 + i)
        done, ret = False, 0.0
        while not done:
            a = bc.predict(o[None].astype(np.float32))[0]
            o, r, te, tr, _ = env.step(a)
            ret += r
            done = te or tr
        scores.append(100 * (ret - lo) / (hi - lo))
    return scores


def ours_in_dmc(path, run, episodes):
    """Our trained BC (RUN/bc.safetensors: a ReLU MLP over raw observations, its
    standardisation folded into the first layer, whose first act_dim outputs are the mean
    action, squashed by tanh where the run says so) scored in dm_control's suite, to tell the policy from the simulator."""
    from safetensors.numpy import load_file
    task, lo, hi = minari_reference(path)  # the rows are not needed here
    w = load_file(str(pathlib.Path(run) / "bc.safetensors"))
    layers = sorted({int(k.split(".")[1]) for k in w if k.split(".")[1].isdigit()})
    # bc.squash_mean: the net's first `tanh_outputs` outputs pass through tanh
    squash = int(w["bc.tanh_outputs"][0]) if "bc.tanh_outputs" in w else 0
    from dm_control import suite
    spec = suite.load(*task.split("-")).action_spec()

    def act(o):
        h = o.astype(np.float32)
        for i in layers:
            h = w[f"bc.{i}.weight"] @ h + w[f"bc.{i}.bias"]
            if i != layers[-1]:
                h = np.maximum(h, 0)
        h[:squash] = np.tanh(h[:squash])
        return np.clip(h[:spec.shape[0]], spec.minimum, spec.maximum)
    return dmc_scores(act, task, lo, hi, episodes)


def ours(path, run, episodes, binary, config, seed):
    cmd = [binary, "train", "--dataset", str(path), "--algo", "bc", "--out", str(run), "--quiet",
           "--seed", str(seed)]
    if config:
        cmd += ["--config", config]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    out = subprocess.run([binary, "eval", str(run), "--episodes", str(episodes), "--json"],
                         check=True, capture_output=True, text=True).stdout
    return [e["normalized_score"] for e in json.loads(out)["episodes"]]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dataset", help="a D4RL-layout .hdf5 under a folder named for its task, or a "
                   "Minari folder of a DMC task that `lmbope data generate` made")
    p.add_argument("--ours", required=True, help="run directory for our BC")
    p.add_argument("--config", help="our --config file")
    p.add_argument("--bin", default="target/debug/lmbope")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="training seed of both")
    p.add_argument("--skip-d3rlpy", action="store_true", help="ours only")
    p.add_argument("--skip-ours", action="store_true", help="d3rlpy only")
    p.add_argument("--ours-in-dmc", action="store_true",
                   help="a DMC Minari folder: also score our trained BC in dm_control's suite")
    p.add_argument("--d3rlpy-standardize", action="store_true",
                   help="d3rlpy with standardised observations (StandardObservationScaler)")
    a = p.parse_args()
    path = pathlib.Path(a.dataset)
    task = path.parent.name
    mean = lambda v: float(np.mean(v)) if v else float("nan")
    std = lambda v: float(np.std(v)) if v else float("nan")
    d = [] if a.skip_d3rlpy else d3rlpy_bc(path, task, a.steps, a.episodes, a.seed,
                                           a.d3rlpy_standardize)
    o = [] if a.skip_ours else ours(path, a.ours, a.episodes, a.bin, a.config, a.seed)
    row = {"dataset": str(path), "episodes": a.episodes, "seed": a.seed,
           "d3rlpy_bc": [round(mean(d), 1), round(std(d), 1)],
           "lmbope_bc": [round(mean(o), 1), round(std(o), 1)]}
    if a.ours_in_dmc and not a.skip_ours:
        od = ours_in_dmc(path, a.ours, a.episodes)
        row["lmbope_bc_in_dm_control"] = [round(mean(od), 1), round(std(od), 1)]
    print(json.dumps(row))


if __name__ == "__main__":
    sys.exit(main())
