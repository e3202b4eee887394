#!/usr/bin/env python3
"""Stable-Baselines3's SAC loop at a full replay buffer, beside `lmbope bench sac --buffer N`
(a dev tool, not part of the product or its tests): the buffer is filled with N transitions
(10,000 uniform-random steps of the environment, repeated), then STEPS environment steps of
SAC's own loop run with one gradient step each (SB3 defaults: 2x256, batch 256). Prints one
JSON line: environment steps per second of the loop.

    python scripts/sb3_sac_full_buffer.py [N] [STEPS] [ENV] [THREADS]
    # e.g. 1000000 2000 Hopper-v5 1

Needs `pip install torch stable-baselines3 "gymnasium[mujoco]" mujoco==3.17.0`.
"""
import json
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC

n = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
env_id = sys.argv[3] if len(sys.argv) > 3 else "Hopper-v5"
threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
torch.set_num_threads(threads)

env = gym.make(env_id)
model = SAC("MlpPolicy", env, buffer_size=max(n, 10_000), learning_starts=0, seed=0, verbose=0)
obs, _ = env.reset(seed=0)
rows = []
for _ in range(10_000):
    a = env.action_space.sample()
    nxt, r, term, trunc, _ = env.step(a)
    rows.append((obs, nxt, a, r, term))
    obs = nxt if not (term or trunc) else env.reset()[0]
buf = model.replay_buffer
for i in range(max(n, 10_000)):
    o, o2, a, r, t = rows[i % len(rows)]
    buf.add(o[None], o2[None], a[None], np.array([r]), np.array([t]), [{}])
start = time.perf_counter()
model.learn(total_timesteps=steps, reset_num_timesteps=False)
secs = time.perf_counter() - start
print(json.dumps({"impl": "sb3", "env": env_id, "buffer": buf.size(), "threads": threads,
                  "loop_env_steps_per_sec": steps / secs}))
