#!/usr/bin/env python3
"""The PyTorch side of `lmbope bench train` (a dev tool, not part of the product or its tests):
the same stages at the same sizes, batch, optimiser and epochs, on the same D4RL-layout file,
timed the same way (batch assembly, Adam steps and one validation pass per epoch included).
Prints one JSON object shaped like `lmbope bench train --json`.

    python -m venv .venv-torch && .venv-torch/bin/pip install torch==2.5.1 h5py
    .venv-torch/bin/python scripts/bench_train_torch.py \\
        experiments/demo_data/hopper-medium-replay-15k.hdf5 --threads 1
    scripts/bench_train_pair.sh          # both, in one run, side by side

Stages, as lmbope trains them (2x256 ReLU MLPs, batch 256, Adam):
  latent    encoder s -> z (9, on the unit sphere), decoder z -> s, K heads (z, a) -> (z', r);
            loss |z'_pred - sg(e(s'))|^2 + (r_pred - r)^2 + 0.3 |d(z) - s|^2, lr 1e-3; with K
            heads the batch is split into K blocks, or (bootstrap) each head gets a whole batch
            of its own resample, the encoder running on all of them.
  ensemble  K heads one after the other, (s, a) -> (delta s, r), MSE, each on a resample.
  bc        s -> (mu, log sigma), Gaussian NLL, log sigma clamped to [-5, 2].
  value     (s, a) -> G, MSE.
  fqe       Q(s, a), target r + 0.99 (1 - done) Q_target(s', a'), Polyak 0.02, lr 3e-4.
"""
import argparse, json, time

import h5py
import numpy as np
import torch
from torch import nn


def mlp(i, o, hidden):
    layers, last = [], i
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, o))
    return nn.Sequential(*layers)


def load(path):
    with h5py.File(path, "r") as f:
        obs = np.asarray(f["observations"], dtype=np.float32)
        act = np.asarray(f["actions"], dtype=np.float32)
        rew = np.asarray(f["rewards"], dtype=np.float32)
        term = np.asarray(f["terminals"], dtype=bool)
        tout = np.asarray(f["timeouts"], dtype=bool) if "timeouts" in f else np.zeros_like(term)
        nxt = np.asarray(f["next_observations"], dtype=np.float32)
    ends = term | tout
    episode = np.concatenate([[0], np.cumsum(ends[:-1])])
    return obs, act, rew, term, nxt, episode


def split(episode, fraction, seed):
    eps = np.unique(episode)
    rng = np.random.default_rng(seed)
    held = set(rng.choice(eps, max(1, int(round(fraction * len(eps)))), replace=False).tolist())
    mask = np.array([e in held for e in episode])
    return np.where(~mask)[0], np.where(mask)[0]


def sphere(z):
    return z / (z.pow(2).sum(1, keepdim=True).sqrt() + 1e-8)


def timed(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--fqe-steps", type=int, default=2000)
    p.add_argument("--latent-heads", default="1,3")
    p.add_argument("--ensemble-heads", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    obs, act, rew, term, nxt, episode = load(a.dataset)
    mean, std = obs.mean(0), obs.std(0) + 1e-6
    s = torch.tensor((obs - mean) / std)
    s2 = torch.tensor((nxt - mean) / std)
    A = torch.tensor(act)
    r = torch.tensor((rew - rew.mean()) / (rew.std() + 1e-6)).unsqueeze(1)
    done = torch.tensor(term.astype(np.float32)).unsqueeze(1)
    train, val = split(episode, 0.1, 0)
    d, ad, bs, hidden, latent = s.shape[1], A.shape[1], 256, [256, 256], 9
    rng = np.random.default_rng(0)
    stages = []

    def record(stage, heads, bootstrap, rows, epochs, copies, secs):
        stages.append({"stage": stage, "heads": heads, "bootstrap": bootstrap, "rows": rows,
                       "epochs": epochs, "secs": secs,
                       "samples_per_sec": rows * epochs * copies / secs})

    def latent_stage(k, bootstrap):
        enc, dec = mlp(d, latent, hidden), mlp(latent, d, hidden)
        heads = nn.ModuleList(mlp(latent + ad, latent + 1, hidden) for _ in range(k))
        opt = torch.optim.Adam([*enc.parameters(), *dec.parameters(), *heads.parameters()], 1e-3)
        res = [rng.choice(train, len(train)) for _ in range(k)] if bootstrap else None

        def loss_of(idx):
            z = sphere(enc(s[idx]))
            with torch.no_grad():
                target = sphere(enc(s2[idx]))
            recon = (dec(z) - s[idx]).pow(2).sum(1).mean()
            m = -(-len(idx) // k)
            lat, rw = [], []
            for h, head in enumerate(heads):
                lo, hi = h * m, min((h + 1) * m, len(idx))
                out = head(torch.cat([z[lo:hi], A[idx[lo:hi]]], 1))
                lat.append((sphere(out[:, :latent]) - target[lo:hi]).pow(2).sum(1))
                rw.append((out[:, latent:] - r[idx[lo:hi]]).pow(2).squeeze(1))
            return torch.cat(lat).mean() + torch.cat(rw).mean() + 0.3 * recon

        def run():
            for _ in range(a.epochs):
                if res is None:
                    order = rng.permutation(train)
                    batches = [order[i:i + bs] for i in range(0, len(order), bs)]
                else:
                    orders = [rng.permutation(x) for x in res]
                    batches = [np.concatenate([o[i:i + bs] for o in orders])
                               for i in range(0, len(train), bs)]
                for idx in batches:
                    loss = loss_of(torch.as_tensor(idx))
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                with torch.no_grad():
                    for i in range(0, len(val), 4096):
                        chunk = val[i:i + 4096]
                        loss_of(torch.as_tensor(np.tile(chunk, k if bootstrap else 1)))

        record("latent", k, bootstrap, len(train), a.epochs, k if bootstrap else 1, timed(run))

    def fit(x, y, loss, lr, bootstrap_seed=None):
        net = mlp(x.shape[1], y.shape[1] * (2 if loss == "nll" else 1), hidden)
        opt = torch.optim.Adam(net.parameters(), lr)
        rows = np.random.default_rng(bootstrap_seed).choice(train, len(train)) \
            if bootstrap_seed is not None else train

        def loss_of(idx):
            out = net(x[idx])
            if loss == "nll":
                mu, log_std = out[:, :y.shape[1]], out[:, y.shape[1]:].clamp(-5, 2)
                return (0.5 * ((y[idx] - mu) / log_std.exp()).pow(2) + log_std).mean()
            return (out - y[idx]).pow(2).mean()

        for _ in range(a.epochs):
            order = rng.permutation(rows)
            for i in range(0, len(order), bs):
                l = loss_of(torch.as_tensor(order[i:i + bs]))
                opt.zero_grad()
                l.backward()
                opt.step()
            with torch.no_grad():
                for i in range(0, len(val), 4096):
                    loss_of(torch.as_tensor(val[i:i + 4096]))

    for k in [int(x) for x in a.latent_heads.split(",") if x]:
        for boot in ([False, True] if k > 1 else [False]):
            latent_stage(k, boot)
    sa = torch.cat([s, A], 1)
    delta = s2 - s
    y_ens = torch.cat([delta, r], 1)
    secs = timed(lambda: [fit(sa, y_ens, "mse", 1e-3, 0xb007 + h) for h in range(a.ensemble_heads)])
    record("ensemble", a.ensemble_heads, True, len(train), a.epochs, a.ensemble_heads, secs)
    record("bc", 1, False, len(train), a.epochs, 1, timed(lambda: fit(s, A, "nll", 1e-3)))
    record("value", 1, False, len(train), a.epochs, 1,
           timed(lambda: fit(sa, torch.tensor(rew / 10.0).unsqueeze(1), "mse", 1e-3)))

    # FQE (SARSA): a' is the dataset's next action (the last row of an episode bootstraps off
    # its own action, close enough for timing).
    nxt_a = torch.cat([A[1:], A[-1:]], 0)
    q, q_t = mlp(d + ad, 1, hidden), mlp(d + ad, 1, hidden)
    q_t.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), 3e-4)
    rw_raw = torch.tensor(rew).unsqueeze(1)

    def fqe():
        for _ in range(a.fqe_steps):
            idx = torch.as_tensor(rng.choice(train, bs))
            with torch.no_grad():
                target = rw_raw[idx] + 0.99 * (1 - done[idx]) * q_t(torch.cat([s2[idx], nxt_a[idx]], 1))
            l = (q(sa[idx]) - target).pow(2).mean()
            opt.zero_grad()
            l.backward()
            opt.step()
            with torch.no_grad():
                for pt, po in zip(q_t.parameters(), q.parameters()):
                    pt.mul_(0.98).add_(0.02 * po)

    record("fqe", 1, False, bs, a.fqe_steps, 1, timed(fqe))
    print(json.dumps({"impl": f"pytorch {torch.__version__}", "dataset": a.dataset,
                      "transitions": len(obs), "obs_dim": d, "act_dim": ad, "batch_size": bs,
                      "hidden": hidden, "threads": a.threads, "stages": stages}))


if __name__ == "__main__":
    main()
