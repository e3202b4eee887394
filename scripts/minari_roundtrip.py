#!/usr/bin/env python3
"""Dev test: a dataset written by `lmbope data convert` loads in Python's minari and h5py with
the same arrays as its source. Run by `make minari-check`, which installs minari into a
throwaway venv; the Rust test suite does not need Python.

  python scripts/minari_roundtrip.py --bin target/debug/lmbope --source PATH.hdf5
"""
import argparse, os, subprocess, sys, tempfile

import h5py
import numpy as np


def d4rl_episodes(path):
    """Episodes of a D4RL file with next_observations, split where terminals | timeouts."""
    f = h5py.File(path, "r")
    obs, nxt, act = f["observations"][:], f["next_observations"][:], f["actions"][:]
    rew, term, tout = f["rewards"][:], f["terminals"][:], f["timeouts"][:]
    eps, s = [], 0
    for i in range(len(rew)):
        if term[i] or tout[i] or i == len(rew) - 1:
            eps.append(dict(observations=np.concatenate([obs[s:i + 1], nxt[i:i + 1]]), actions=act[s:i + 1],
                            rewards=rew[s:i + 1], terminations=term[s:i + 1], truncations=~term[s:i + 1] & (np.arange(s, i + 1) == i)))
            s = i + 1
    return eps


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bin", required=True)
    p.add_argument("--source", required=True)
    a = p.parse_args()
    import minari
    with tempfile.TemporaryDirectory() as root:
        out = os.path.join(root, "lmbope", "roundtrip-v0")
        subprocess.run([a.bin, "data", "convert", a.source, out], check=True)
        os.environ["MINARI_DATASETS_PATH"] = root
        ds = minari.load_dataset("lmbope/roundtrip-v0")
        ref = d4rl_episodes(a.source)
        assert ds.total_episodes == len(ref), (ds.total_episodes, len(ref))
        assert ds.total_steps == sum(len(e["rewards"]) for e in ref)
        for got, want in zip(ds.iterate_episodes(), ref):
            for k in ("observations", "actions", "rewards", "terminations", "truncations"):
                g, w = np.asarray(getattr(got, k)), np.asarray(want[k])
                assert g.shape == w.shape, (k, g.shape, w.shape)
                assert np.array_equal(g, w), k
        # h5py reads the same file directly.
        with h5py.File(os.path.join(out, "data", "main_data.hdf5"), "r") as f:
            assert f["episode_0/terminations"].dtype == np.bool_
            assert np.array_equal(f["episode_0/observations"][:], ref[0]["observations"])
        print(f"minari round trip: {ds.total_episodes} episodes, {ds.total_steps} steps identical "
              f"(minari {minari.__version__}, ref scores {ds.storage.metadata.get('ref_min_score')} / {ds.storage.metadata.get('ref_max_score')})")

        # And a Minari dataset back to D4RL: the same numbers again.
        back = os.path.join(root, "back.hdf5")
        subprocess.run([a.bin, "data", "convert", out, back], check=True)
        for got, want in zip(d4rl_episodes(back), ref):
            for k in want:
                assert np.array_equal(got[k], want[k]), k
        print("minari -> d4rl: identical")


if __name__ == "__main__":
    main()
