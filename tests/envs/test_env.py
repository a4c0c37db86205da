"""HighwayOffRampEnv on real SUMO (libsumo): API, scenarios, determinism, errors."""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gitsr
from gitsr.testing import rss_mib
from gitsr.envs import CavStatus, Departure

KEEP, LEFT, RIGHT = 4, 1, 7  # (lat, lon) = (keep, maintain), (left, maintain), (right, maintain)


def run_episode(env, policy, **reset_kwargs):
    obs, info = env.reset(**reset_kwargs)
    trace = [(obs, 0.0, info)]
    t = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, t))
        trace.append((obs, reward, info))
        t += 1
        if terminated or truncated:
            return trace, terminated, truncated


def test_registered_and_check_env():
    env = gym.make(gitsr.ENV_ID)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_spaces(make_env):
    env = make_env()
    assert env.action_space == gym.spaces.MultiDiscrete([9, 9, 9, 9])
    space = env.observation_space
    assert space["agent_grid"].shape == (4, 3, 51)
    assert space["features"].shape == (14, 10)
    assert space["adjacency"].shape == (14, 14)
    obs, info = env.reset(seed=3)
    assert space.contains(obs)
    assert info["cav_status"].tolist().count(CavStatus.DRIVING) >= 1


def test_same_seed_same_everything(make_env):
    env = make_env()
    rng_policy = lambda seed: (lambda rng: (lambda obs, t: rng.integers(0, 9, 4)))(np.random.default_rng(seed))
    a, *_ = run_episode(env, rng_policy(1), seed=7)
    b, *_ = run_episode(env, rng_policy(1), seed=7)
    env.close()
    c, *_ = run_episode(make_env(), rng_policy(1), seed=7)  # a fresh env in the same process
    assert len(a) == len(b) == len(c)
    for (oa, ra, ia), (ob, rb, ib), (oc, rc, ic) in zip(a, b, c):
        assert ra == rb == rc
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
            np.testing.assert_array_equal(oa[key], oc[key])
    assert a[-1][2]["metrics"] == b[-1][2]["metrics"] == c[-1][2]["metrics"]


def test_different_seeds_differ(make_env):
    env = make_env()
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not all(np.array_equal(o1[k], o2[k]) for k in o1)


def test_hand_placed_vehicles_in_the_observation(make_env):
    env = make_env(n_cavs=2, n_hdvs=2, cav_exits=(1, 2))
    obs, info = env.reset(seed=0, options={"departures": [
        Departure("cav", 0, lane=1, x=100.0, speed=10.0),
        Departure("cav", 1, lane=0, x=130.0, speed=20.0),
        Departure("hdv", 0, lane=2, x=110.0, speed=5.0),
        Departure("hdv", 1, lane=2, x=170.0, speed=5.0),
    ]})
    assert info["time"] == 0.5  # inserted in the first step, not moved yet
    f = obs["features"]
    np.testing.assert_allclose(f[:, :4], [[0.25, 0.4, 2, 1], [0.325, 0.8, 1, 2], [0.275, 0.2, 3, 3], [0.425, 0.2, 3, 3]],
                               rtol=1e-6)
    # headways of CAV 0 (x=100): ahead lane 0 -> CAV 1 at 30 m, lane 2 -> HDV 0 at 10 m; nothing behind
    np.testing.assert_allclose(f[0, 4:], [30 / 400, 1, 10 / 400, 1, 1, 1], rtol=1e-6)
    g = obs["agent_grid"][0]
    assert np.allclose(g[1, 23:26], 0.4)  # itself, centre column of lane 1
    assert np.allclose(g[2, 28:31], 0.2)  # HDV 0, 5..10 m ahead
    assert np.allclose(g[0, 38:41], 0.8)  # CAV 1, 25..30 m ahead
    assert np.count_nonzero(g) == 9  # HDV 1 is 70 m ahead: not perceived
    assert obs["adjacency"].tolist() == [[1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 0, 0], [0, 1, 0, 0]]
    assert obs["scene_ego"].tolist() == [[1, 50], [0, 65]]


def test_right_lane_in_time_takes_ramp_1(make_env):
    env = make_env(n_cavs=1, n_hdvs=0, cav_exits=(1,))
    trace, terminated, _ = run_episode(env, lambda o, t: [RIGHT], seed=0,
                                       options={"departures": [Departure("cav", 0, lane=2, x=20.0)]})
    info = trace[-1][2]
    assert terminated and info["cav_status"].tolist() == [CavStatus.EXITED]
    assert info["metrics"]["success_rate"] == 1.0 and info["metrics"]["collisions"] == 0
    # it left at the diverge: its last observed position is at most one step (5 m at 10 m/s) before 250 m
    last_x = max(o["features"][0, 0] for o, _, _ in trace) * 400
    assert 245.0 <= last_x <= 250.0
    # the intention reward rose while it drove the last 50 m in lane 0
    intention = [i["reward_intention"] for _, _, i in trace[1:]]
    assert max(intention) > 0.9 and intention[-1] == 0.0


def test_left_lane_misses_ramp_and_drives_on(make_env):
    env = make_env(n_cavs=1, n_hdvs=0, cav_exits=(1,))
    trace, terminated, truncated = run_episode(env, lambda o, t: [KEEP], seed=0,
                                               options={"departures": [Departure("cav", 0, lane=2, x=20.0)]})
    info = trace[-1][2]
    # no stall at the diverge: it drove the whole road (395 m at 10 m/s ~ 80 steps) well inside the time limit
    assert terminated and not truncated and len(trace) - 1 < 90
    assert info["cav_status"].tolist() == [CavStatus.LEFT_END]
    assert info["metrics"]["success_rate"] == 0.0
    assert max(o["features"][0, 0] for o, _, _ in trace) * 400 > 380.0
    assert all(i["reward_intention"] == 0 for _, _, i in trace[1:])


def test_exit2_cav_in_right_lane_passes_ramp_1(make_env):
    env = make_env(n_cavs=1, n_hdvs=0, cav_exits=(2,))
    trace, terminated, _ = run_episode(env, lambda o, t: [KEEP], seed=0,
                                       options={"departures": [Departure("cav", 0, lane=0, x=200.0, speed=20.0)]})
    xs = [o["features"][0, 0] * 400 for o, _, _ in trace if o["vehicle_mask"][0]]
    assert min(xs) < 250.0 < max(xs)  # observed on the main road both before and after ramp 1
    assert terminated and trace[-1][2]["cav_status"].tolist() == [CavStatus.EXITED]


def test_two_cavs_steered_into_each_other_collide(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2))
    deps = [Departure("cav", 0, lane=0, x=50.0), Departure("cav", 1, lane=1, x=50.0)]
    trace, terminated, _ = run_episode(env, lambda o, t: [LEFT, KEEP], seed=0, options={"departures": deps})
    info = trace[-1][2]
    assert terminated and len(trace) == 2  # one step
    assert info["collisions"] == 1 and info["reward_collision"] == -1.0
    assert info["cav_status"].tolist() == [CavStatus.COLLIDED, CavStatus.COLLIDED]
    assert info["metrics"]["collisions"] == 1 and info["metrics"]["success_rate"] == 0.0
    assert trace[-1][1] == pytest.approx(-9.0)  # w_collision * R_collision, nobody left for the other terms


def test_close_but_apart_is_no_collision(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2))
    # one metre bumper to bumper, same speed: closer than minGap (2.5 m) but no physical contact. SUMO
    # would delay a departure that close (the env warns of that), so cav0 is moved there once both drive
    deps = [Departure("cav", 0, lane=1, x=50.0), Departure("cav", 1, lane=1, x=80.0)]
    env.reset(seed=0, options={"departures": deps})
    lane = env.sumo.vehicle.getLaneID("cav1")
    env.sumo.vehicle.moveTo("cav0", lane, env.sumo.vehicle.getLanePosition("cav1") - 6.0)
    for _ in range(5):
        _, _, _, _, info = env.step([KEEP, KEEP])
        assert info["collisions"] == 0
        gap = env.sumo.vehicle.getLanePosition("cav1") - 5.0 - env.sumo.vehicle.getLanePosition("cav0")
        assert env.sumo.vehicle.getLaneID("cav0") == lane and 0.5 < gap < 1.5  # SUMO's own positions


def test_reward_is_the_weighted_sum_of_its_terms(make_env):
    env = make_env(w_speed=2.0, w_collision=5.0, w_intention=7.0)
    rng = np.random.default_rng(0)
    trace, *_ = run_episode(env, lambda o, t: rng.integers(0, 9, 4), seed=11)
    total = 0.0
    for _, reward, info in trace[1:]:
        want = 2.0 * info["reward_speed"] + 5.0 * info["reward_collision"] + 7.0 * info["reward_intention"]
        assert reward == pytest.approx(want)
        total += reward
    metrics = trace[-1][2]["metrics"]
    assert metrics["return"] == pytest.approx(total)
    assert set(metrics) == {"success_rate", "collisions", "mean_speed", "return"}
    assert 0.0 <= metrics["mean_speed"] <= 25.0


def test_truncation_at_the_time_limit(make_env):
    env = make_env(max_episode_steps=10)
    trace, terminated, truncated = run_episode(env, lambda o, t: [KEEP] * 4, seed=0)
    assert truncated and not terminated and len(trace) == 11
    assert "metrics" in trace[-1][2]


def test_sumo_native_policy_leaves_by_the_right_ramps(make_env):
    env = make_env(cav_control="sumo")
    trace, terminated, _ = run_episode(env, lambda o, t: [0] * 4, seed=0)
    assert terminated
    assert trace[-1][2]["metrics"]["success_rate"] == 1.0


@pytest.mark.parametrize("action, match", [
    ([4, 4, 4], "shape"),
    ([[4, 4, 4, 4]], "shape"),
    ([4, 4, 4, 9], "0..8"),
    ([4, 4, -1, 4], "0..8"),
    ([4.5, 4, 4, 4], "integers"),
    (["a", "b", "c", "d"], "integers"),
])
def test_bad_actions_raise(make_env, action, match):
    env = make_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    env.step(np.array([4.0, 4.0, 4.0, 4.0]))  # integral floats are fine


def test_lane_change_off_the_road_is_a_no_op(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2))
    env.reset(seed=0, options={"departures": [Departure("cav", 0, lane=0, x=50.0), Departure("cav", 1, lane=2, x=80.0)]})
    obs, *_ = env.step([RIGHT, LEFT])
    assert obs["features"][:2, 2].tolist() == [1, 3]


def test_step_before_reset_and_after_end_raise(make_env):
    env = make_env(max_episode_steps=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step([KEEP] * 4)
    env.reset(seed=0)
    env.step([KEEP] * 4)
    with pytest.raises(RuntimeError, match="reset"):
        env.step([KEEP] * 4)


def test_bad_arguments_and_options(make_env):
    with pytest.raises(ValueError, match="cav_exits"):
        make_env(n_cavs=2, cav_exits=(1, 3))
    with pytest.raises(ValueError, match="cav_control"):
        make_env(cav_control="human")
    with pytest.raises(ValueError, match="render_mode"):
        make_env(render_mode="human")
    env = make_env()
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"departure": []})
    with pytest.raises(ValueError, match="lane 5"):
        env.reset(options={"departures": [Departure("cav", 0, lane=5)]})
    with pytest.raises(ValueError, match="at least one CAV"):
        env.reset(options={"departures": [Departure("hdv", 0)]})
    with pytest.raises(ValueError, match="kind"):
        env.reset(options={"departures": [Departure("bus", 0)]})


def test_sumo_failure_is_reported_and_recovered(make_env):
    env = make_env(sumo_args=["--no-such-option", "1"])
    with pytest.raises(RuntimeError, match="SUMO failed"):
        env.reset(seed=0)
    env.close()
    good = make_env()
    good.reset(seed=0)
    good.step([KEEP] * 4)


def test_second_live_env_raises_and_close_is_idempotent(make_env):
    first = make_env()
    first.reset(seed=0)
    second = make_env(sumo_backend="libsumo")  # asks for libsumo itself: refused while the first holds it
    with pytest.raises(RuntimeError, match="one simulation per process"):
        second.reset(seed=0)
    first.step([KEEP] * 4)  # the first one's simulation is untouched
    first.close()
    first.close()
    second.reset(seed=0)  # now it may run
    second.step([KEEP] * 4)
    with pytest.raises(RuntimeError, match="closed"):
        first.reset(seed=0)


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs /proc")
def test_thousand_resets_do_not_grow_memory(make_env):
    env = make_env()
    for seed in range(50):
        env.reset(seed=seed)
    before = rss_mib()
    for seed in range(1000):
        env.reset(seed=seed)
    assert rss_mib() - before < 20.0


def test_closing_the_first_env_lets_a_refused_second_one_run():
    """Through gym.make, as users build it: a refused first reset must not break the env's later steps."""
    first, second = gym.make(gitsr.ENV_ID), gym.make(gitsr.ENV_ID, sumo_backend="libsumo")
    try:
        first.reset(seed=0)
        with pytest.raises(RuntimeError, match="one simulation per process"):
            second.reset(seed=0)
        first.close()
        second.reset(seed=0)
        for _ in range(3):
            second.step(np.full(4, KEEP))
    finally:
        first.close()
        second.close()


def test_copy_and_pickle_are_refused(make_env):
    import copy
    import pickle

    env = make_env()
    env.reset(seed=0)
    for attempt in (lambda: copy.deepcopy(env), lambda: pickle.dumps(env), lambda: copy.deepcopy(gym.make(gitsr.ENV_ID))):
        with pytest.raises(TypeError, match="cannot be copied or pickled"):
            attempt()
    env.step([KEEP] * 4)  # the original is untouched


@pytest.mark.parametrize("args", [["--step-length", "2"], ["--step-length=2"], ["--seed", "3"], ["-n", "x.net.xml"],
                                  ["--collision.action", "warn"], ["--end", "10"]])
def test_sumo_args_may_not_override_what_the_env_owns(make_env, args):
    with pytest.raises(ValueError, match=f"sumo_args may not set .*{args[0].split('=')[0]}"):
        make_env(sumo_args=args)


def test_output_sumo_args_are_passed_through(make_env, tmp_path):
    out = tmp_path / "summary.xml"
    env = make_env(sumo_args=["--summary-output", str(out)], max_episode_steps=2)
    env.reset(seed=0)
    env.step([KEEP] * 4)
    env.step([KEEP] * 4)
    env.close()
    assert "<step " in out.read_text()


@pytest.mark.parametrize("kwargs, match", [
    ({"n_lanes": 2.7}, "n_lanes must be an integer >= 1, got 2.7"),
    ({"n_cavs": 4.0}, "n_cavs must be an integer"),
    ({"n_hdvs": "10"}, "n_hdvs must be an integer"),
    ({"max_episode_steps": 99.5}, "max_episode_steps must be an integer"),
    ({"grid_cells": True}, "grid_cells must be an integer"),
    ({"cav_exits": (1, 1.5, 2, 2)}, r"cav_exits\[1\] must be an integer >= 1, got 1.5"),
    ({"exits": []}, "at least one off-ramp"),
    ({"sumo_args": "--summary-output x.xml"}, "list of options"),
])
def test_non_integer_counts_and_empty_exits_are_refused(make_env, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env(**kwargs)


@pytest.mark.parametrize("x", [250.0, 259.0, 267.9, 370.0, 380.0])
def test_a_departure_inside_a_diverge_junction_is_refused(make_env, x):
    env = make_env()
    with pytest.raises(ValueError, match="inside the diverge junction"):
        env.reset(options={"departures": [Departure("cav", 0, lane=1, x=x)]})


@pytest.mark.parametrize("x", [249.0, 269.0, 300.0, 389.0])
def test_a_departure_next_to_a_junction_starts_where_asked(make_env, x):
    env = make_env()
    obs, _ = env.reset(options={"departures": [Departure("cav", 3, lane=1, x=x)]})
    assert obs["features"][3, 0] * 400 == pytest.approx(x, abs=1e-3)  # inserted in the first step, not moved yet


def test_with_sumo_safety_the_same_steering_does_not_collide(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2), cav_safety="sumo")
    deps = [Departure("cav", 0, lane=0, x=50.0), Departure("cav", 1, lane=1, x=50.0)]
    trace, _, _ = run_episode(env, lambda o, t: [LEFT, KEEP] if t < 3 else [KEEP, KEEP], seed=0,
                              options={"departures": deps})
    assert sum(info["collisions"] for *_, info in trace[1:]) == 0  # the change into CAV 1 is not made
    assert trace[1][0]["features"][0, 2] == 1  # CAV 0 still in lane 0 (lane feature 1) after the request
    with pytest.raises(ValueError, match="cav_safety"):
        make_env(cav_safety="on")


def test_the_success_term_counts_each_ramp_taken_once(make_env):
    env = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2), w_success=10.0)
    deps = [Departure("cav", 0, lane=0, x=200.0), Departure("cav", 1, lane=0, x=20.0)]
    trace, terminated, _ = run_episode(env, lambda o, t: [KEEP, KEEP], seed=0, options={"departures": deps})
    success = [info["reward_success"] for _, _, info in trace[1:]]
    assert terminated and sorted(success)[-2:] == [1.0, 1.0] and sum(success) == 2.0  # each CAV once
    for _, reward, info in trace[1:]:
        want = (3.0 * info["reward_speed"] + 9.0 * info["reward_collision"] + 15.0 * info["reward_intention"]
                + 10.0 * info["reward_success"])
        assert reward == pytest.approx(want)
    paper = make_env(n_cavs=2, n_hdvs=0, cav_exits=(1, 2))
    assert "success" not in paper.reward_weights  # the paper's reward: three terms


def test_each_cavs_own_reward_is_its_share_of_the_terms(make_env):
    env = make_env(n_cavs=3, n_hdvs=2, cav_exits=(1, 1, 2), w_success=10.0)
    deps = [Departure("cav", 0, lane=0, x=50.0), Departure("cav", 1, lane=1, x=50.0),
            Departure("cav", 2, lane=0, x=300.0), Departure("hdv", 0, lane=1, x=150.0),
            Departure("hdv", 1, lane=2, x=20.0)]
    exit_x = np.array([250.0, 250.0, 370.0])
    obs, info = env.reset(seed=0, options={"departures": deps})
    status = info["cav_status"]
    seen_collision = seen_success = False
    for t in range(40):
        obs, reward, terminated, truncated, info = env.step([LEFT if t == 0 else KEEP, KEEP, KEEP])
        f, present = obs["features"][:3], obs["agent_mask"].astype(bool)
        x, v, lane = f[:, 0] * 400.0, f[:, 1] * 25.0, f[:, 2] - 1
        dist = exit_x - x
        intention = np.where(present & (lane == 0) & (dist >= 0) & (dist <= 50), 1 - dist / 50, 0.0)
        collided = (info["cav_status"] == CavStatus.COLLIDED) & (status != CavStatus.COLLIDED)
        succeeded = (info["cav_status"] == CavStatus.EXITED) & (status != CavStatus.EXITED)
        want = 3.0 * np.where(present, v / 25.0, 0.0) - 9.0 * collided + 15.0 * intention + 10.0 * succeeded
        np.testing.assert_allclose(info["cav_reward"], want, rtol=1e-4, atol=1e-4)
        seen_collision |= collided.any()
        seen_success |= succeeded.any()
        status = info["cav_status"]
        if terminated or truncated:
            break
    assert seen_collision and seen_success  # CAV 0 changes into CAV 1; CAV 2 takes its ramp


@pytest.mark.parametrize("env_id", list(gitsr.envs.TASKS))
def test_make_gives_every_keyword_to_the_task(env_id, tmp_path):
    # gymnasium.make takes max_episode_steps for a TimeLimit of its own: the task never saw it, and the
    # episode was cut without info["metrics"] (a KeyError in gitsr fit with --data.env_kwargs.max_episode_steps)
    env = gitsr.envs.make(env_id, max_episode_steps=3, network_cache=tmp_path)
    try:
        assert type(env) is gitsr.envs.task_class(env_id) and env.max_episode_steps == 3
        env.reset(seed=0)
        for t in range(3):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert truncated and not terminated and "metrics" in info
    finally:
        env.close()
    with pytest.raises(ValueError, match=r"takes no argument 'n_hdv' \(did you mean 'n_hdvs'\?\)"):
        gitsr.envs.make(env_id, n_hdv=3)
