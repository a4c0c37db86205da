"""Collisions of uniformly random *allowed* actions, with and without the joint-action shield.

Each CAV draws its action uniformly among the actions the env's ``action_mask`` allows
(:mod:`gitsr.envs.masking`); the per-CAV mask cannot see two CAVs changing into one gap in the same step.
The same episodes (env seeds ``--seed``, ``--seed + 1``, ..., and the policy's random stream seeded by the
episode's seed) are run twice: the drawn actions executed as drawn ("plain"), then passed through
:func:`gitsr.envs.shield.shield` first ("shield"; the two runs part ways at the first replaced action).
Printed for each: collisions per episode, success rate, mean speed (m/s, the env's metrics, averaged over
episodes); for the shield its replacements per CAV step and its time per env step (the env's ``_shield``
call, which reuses the observation's action mask: the env runs with ``action_mask=True``); then every
collision involving a CAV: who with whom (CAV-CAV, CAV-HDV; collider first), where (main road, junction,
ramp), SUMO's collision type, and whether a CAV involved was changing lane; and each collision left under
the shield in full.

"plain" is the env with ``cav_safety="off"`` (SUMO's own checks off for the CAVs), "shield" the same env
with ``cav_safety="shield"``: the env's own shield, as a learner gets it (its time per step is the env's
``_shield`` call: ``can_change``, the rule for a CAV whose back is still in a junction, and
:func:`~gitsr.envs.shield.shield`). ``--policy any`` draws among all 9 actions instead (the mask then
enforced by the shield alone).

    python benchmarks/shield.py [--episodes 100] [--env gitsr/HighwayOffRamp-v0] [--seed 7000]
        [--env-kwargs '{"n_hdvs": 20}'] [--only plain|shield] [--policy allowed|any]
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np


def random_allowed(rng: np.random.Generator, allowed: np.ndarray) -> np.ndarray:
    """One action per CAV, uniform among its allowed ones."""
    return np.where(allowed.astype(bool), rng.random(allowed.shape), -1.0).argmax(-1)


def run(env_id: str, seeds, use_shield: bool, env_kwargs: dict, policy: str = "allowed") -> dict:
    import gitsr.envs
    from gitsr.envs.actions import LAT_KEEP, split

    env = gitsr.envs.make(env_id, action_mask=True, cav_safety="shield" if use_shield else "off", **env_kwargs)
    shield_time = [0.0]
    if use_shield:  # timed where the env calls it: its can_change, the junction rule and shield() itself
        inner = env._shield

        def timed(action):
            t0 = time.perf_counter()
            try:
                return inner(action)
            finally:
                shield_time[0] += time.perf_counter() - t0

        env._shield = timed
    collisions, success, speed, steps, cav_steps, n_replaced = [], [], [], 0, 0, 0
    remaining = []
    try:
        for seed in seeds:
            rng = np.random.default_rng(seed)
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                allowed = obs["action_mask"] if policy == "allowed" else np.ones_like(obs["action_mask"])
                action = random_allowed(rng, allowed)
                state = env._state
                before = {k: (int(state.lane[k]), round(float(state.x[k]), 2), round(float(state.v[k]), 2))
                          for k in np.flatnonzero(state.present)}
                cav_steps += int(state.present[:env.n_cavs].sum())
                obs, _, term, trunc, info = env.step(action)
                executed = info.get("executed_action", action)
                n_replaced += int(np.sum(info.get("shield_replaced", 0)))
                steps += 1
                done = term or trunc
                for col in env.sumo.simulation.getCollisions():
                    ids = (col.collider, col.victim)
                    if not any(v.startswith("cav") for v in ids):
                        continue
                    slots = [env._slot[v] for v in ids]
                    # a CAV whose executed action asked for a lane change (HDVs: unknown, False)
                    changed = [bool(k < env.n_cavs and split(executed[k])[0] != LAT_KEEP) for k in slots]
                    lane = col.lane
                    where = ("junction" if lane.startswith(":") else
                             "ramp" if lane.startswith(("exit", "ramp")) else "main")
                    remaining.append({
                        "seed": seed, "t": info["time"], "pair": "-".join(v[:3].upper() for v in ids),
                        "collider": col.collider, "victim": col.victim, "type": col.type, "lane": lane,
                        "where": where, "pos": round(col.pos, 1),
                        "before": {v: before.get(k) for v, k in zip(ids, slots)},
                        "changed_lane": dict(zip(ids, changed)),
                    })
            m = info["metrics"]
            collisions.append(m["collisions"])
            success.append(m["success_rate"])
            speed.append(m["mean_speed"])
    finally:
        env.close()
    out: dict = {"collisions_per_episode": float(np.mean(collisions)), "success_rate": float(np.mean(success)),
           "mean_speed": float(np.mean(speed)), "steps": steps}
    if use_shield:
        out["replaced_per_cav_step"] = n_replaced / max(cav_steps, 1)
        out["shield_us_per_step"] = 1e6 * shield_time[0] / max(steps, 1)
    out["collision_kinds"] = dict(Counter(f"{c['pair']} {c['where']} {c['type']}"
                                          f"{' (CAV lane change)' if any(c['changed_lane'].values()) else ''}"
                                          for c in remaining))
    out["collisions"] = remaining
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--env", default="gitsr/HighwayOffRamp-v0",
                        choices=["gitsr/HighwayOffRamp-v0", "gitsr/HighwayMerge-v0"])
    parser.add_argument("--seed", type=int, default=7000, help="the first episode's seed (then seed + 1, ...)")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON object of further env arguments")
    parser.add_argument("--only", choices=["shield", "plain"], help="run one of the two only")
    parser.add_argument("--policy", choices=["allowed", "any"], default="allowed",
                        help="draw uniformly among the allowed actions (default) or among all 9")
    args = parser.parse_args()
    seeds = range(args.seed, args.seed + args.episodes)
    result: dict = {"env": args.env, "episodes": args.episodes}
    kwargs = f" {json.dumps(args.env_kwargs)}" if args.env_kwargs else ""
    print(f"{args.env}{kwargs}, {args.episodes} episodes, seeds {seeds.start}..{seeds.stop - 1}, "
          f"policy: uniform among {'the allowed' if args.policy == 'allowed' else 'all 9'} actions")
    for name, use in (("plain", False), ("shield", True)):
        if args.only in (None, name):
            result[name] = run(args.env, seeds, use, args.env_kwargs, args.policy)
    for name in ("plain", "shield"):
        if name in result:
            r = result[name]
            print(f"{name:>6}: {r['collisions_per_episode']:.3f} collisions/episode, success {r['success_rate']:.3f}, "
                  f"mean speed {r['mean_speed']:.2f} m/s"
                  + (f", replaced {r['replaced_per_cav_step']:.3f} per CAV step, shield "
                     f"{r['shield_us_per_step']:.0f} us/step" if name == "shield" else ""))
            print(f"        collisions by kind: {r['collision_kinds']}")
    if "shield" in result:
        for c in result["shield"]["collisions"]:
            print("        ", json.dumps(c))


if __name__ == "__main__":
    main()
