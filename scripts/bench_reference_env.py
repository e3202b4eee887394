#!/usr/bin/env python3
"""Env steps/s of the reference simulators, measured the way `lmbope bench env` measures ours:
uniform random actions, resets counted, one copy on one thread; and 16 copies stepped together
(gymnasium's SyncVectorEnv on one process, AsyncVectorEnv with one process per copy).
Prints JSON. Dev tool: needs the reference venv (`make reference-venv`)."""
import argparse, json, os, time

os.environ.setdefault("MUJOCO_GL", "disable")
import numpy as np

GYM = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}
DMC = {"humanoid-run": ("humanoid", "run"), "quadruped-run": ("quadruped", "run")}


def gym_single(env_id, steps):
    import gymnasium as gym
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    lo, hi = env.action_space.low, env.action_space.high
    t = time.perf_counter()
    ep = 0
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(lo, hi))
        if term or trunc:
            ep += 1
            env.reset(seed=ep)
    return steps / (time.perf_counter() - t)


def gym_vector(env_id, steps, copies, asynchronous):
    import gymnasium as gym
    envs = gym.make_vec(env_id, num_envs=copies, vectorization_mode="async" if asynchronous else "sync")
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    lo, hi = envs.single_action_space.low, envs.single_action_space.high
    n = max(1, steps // copies)
    t = time.perf_counter()
    for _ in range(n):
        envs.step(rng.uniform(lo, hi, size=(copies, len(lo))))
    rate = n * copies / (time.perf_counter() - t)
    envs.close()
    return rate


def dmc_single(domain, task, steps):
    from dm_control import suite
    env = suite.load(domain, task, task_kwargs={"random": 0})
    spec = env.action_spec()
    env.reset()
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        if ts.last():
            env.reset()
    return steps / (time.perf_counter() - t)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--copies", type=int, default=16)
    a = p.parse_args()
    out = []
    for name, env_id in GYM.items():
        out.append({"task": name, "reference": f"gymnasium {env_id}",
                    "single_steps_per_sec": gym_single(env_id, a.steps),
                    "vectorized": [
                        {"mode": "sync (1 process)", "copies": a.copies, "steps_per_sec": gym_vector(env_id, a.steps, a.copies, False)},
                        {"mode": "async (1 process per copy)", "copies": a.copies, "steps_per_sec": gym_vector(env_id, a.steps, a.copies, True)},
                    ]})
    for name, (d, t) in DMC.items():
        out.append({"task": name, "reference": f"dm_control {d}-{t}", "single_steps_per_sec": dmc_single(d, t, a.steps)})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
