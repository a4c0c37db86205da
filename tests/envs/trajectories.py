"""Recorded trajectories: a digest of every step (observation, reward, terminated, truncated, info) of fixed
episodes of both tasks, so that a change inside the envs that should change nothing is checked to change no bit.

``python -m tests.envs.trajectories --record`` writes ``tests/envs/data/trajectories.json`` from the current
code (only when a change is meant to change the envs' behaviour: say so in the commit);
``python -m tests.envs.trajectories`` checks every recorded episode (``tests/envs/test_trajectories.py``
checks a subset of them in the test run).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
from pathlib import Path

import numpy as np

DATA = Path(__file__).with_name("data") / "trajectories.json"

# (task, env arguments, policy, seeds): 52 off-ramp episodes, 28 merge ones
CASES: list[tuple[str, dict, str, range]] = [
    ("gitsr/HighwayOffRamp-v0", {}, "random", range(0, 15)),
    ("gitsr/HighwayOffRamp-v0", {"action_mask": True}, "masked", range(100, 106)),
    ("gitsr/HighwayOffRamp-v0", {"cav_safety": "shield", "action_mask": True}, "masked", range(200, 206)),
    ("gitsr/HighwayOffRamp-v0", {"cav_safety": "shield"}, "random", range(250, 253)),
    ("gitsr/HighwayOffRamp-v0", {"cav_safety": "sumo"}, "random", range(300, 305)),
    ("gitsr/HighwayOffRamp-v0", {"cav_control": "sumo"}, "keep", range(400, 404)),
    ("gitsr/HighwayOffRamp-v0", {"w_success": 2.0, "n_cavs": 6, "n_hdvs": 4, "exits": [150.0, 250.0, 370.0]},
     "random", range(500, 505)),
    ("gitsr/HighwayOffRamp-v0", {}, "keep", range(600, 605)),
    ("gitsr/HighwayOffRamp-v0", {"cav_safety": "shield", "action_mask": True, "route_mask": True}, "masked",
     range(700, 703)),
    ("gitsr/HighwayMerge-v0", {}, "random", range(0, 8)),
    ("gitsr/HighwayMerge-v0", {"action_mask": True}, "masked", range(100, 104)),
    ("gitsr/HighwayMerge-v0", {"cav_safety": "shield", "action_mask": True}, "masked", range(200, 204)),
    ("gitsr/HighwayMerge-v0", {"cav_safety": "sumo"}, "random", range(300, 303)),
    ("gitsr/HighwayMerge-v0", {"cav_control": "sumo"}, "keep", range(400, 403)),
    ("gitsr/HighwayMerge-v0", {"n_cavs": 3, "n_ramp_cavs": 2, "w_merge": 7.0}, "random", range(500, 503)),
    ("gitsr/HighwayMerge-v0", {"cav_safety": "shield", "action_mask": True, "route_mask": True}, "masked",
     range(700, 703)),
]


def episodes() -> list[tuple[str, dict, str, int]]:
    return [(task, kwargs, policy, seed) for task, kwargs, policy, seeds in CASES for seed in seeds]


def key(task: str, kwargs: dict, policy: str, seed: int) -> str:
    return f"{task} {json.dumps(kwargs, sort_keys=True)} {policy} {seed}"


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(k.encode())
            _feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode() + str(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, (bool, np.bool_)):
        h.update(b"T" if value else b"F")
    elif isinstance(value, (int, np.integer)):
        h.update(b"i" + str(int(value)).encode())
    elif isinstance(value, (float, np.floating)):
        h.update(b"f" + struct.pack("<d", float(value)))
    else:
        raise TypeError(f"cannot digest {type(value).__name__}: {value!r}")


def run_episode(task: str, kwargs: dict, policy: str, seed: int, network_cache=None) -> dict:
    """One episode's per-step digest and its metrics."""
    import gitsr.envs

    env = gitsr.envs.make(task, sumo_backend="libsumo", network_cache=network_cache, **kwargs)
    try:
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        h = hashlib.sha256()
        _feed(h, obs)
        _feed(h, info)
        steps, done = 0, False
        while not done:
            if policy == "random":
                action = rng.integers(0, 9, env.n_cavs)
            elif policy == "masked":  # uniformly among the allowed actions
                action = np.array([rng.choice(np.flatnonzero(row)) for row in obs["action_mask"]])
            else:
                action = np.full(env.n_cavs, 4)
            obs, reward, terminated, truncated, info = env.step(action)
            for part in (obs, reward, terminated, truncated, info):
                _feed(h, part)
            steps += 1
            done = terminated or truncated
        return {"steps": steps, "digest": h.hexdigest(), "metrics": info["metrics"]}
    finally:
        env.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--record", action="store_true", help="write the digests of the current code")
    args = parser.parse_args(argv)
    recorded = {} if args.record else json.loads(DATA.read_text())
    out, bad = {}, 0
    for episode in episodes():
        k = key(*episode)
        got = run_episode(*episode)
        out[k] = got
        if not args.record:
            same = recorded[k]["digest"] == got["digest"]
            bad += not same
            print(("same " if same else "DIFFERENT ") + k, flush=True)
    if args.record:
        DATA.parent.mkdir(exist_ok=True)
        DATA.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(out)} episodes in {DATA}")
    else:
        print(f"{len(out) - bad} of {len(out)} episodes bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
