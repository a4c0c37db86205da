"""HighwayMergeEnv on real SUMO: the road, merging and failing to, references, determinism, errors."""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gitsr
from gitsr.testing import rss_mib
from gitsr.envs import CavStatus, Departure
from gitsr.envs.actions import KEEP, LAT_LEFT, LAT_RIGHT, LON_MAINTAIN, compose
from gitsr.evaluation import KeepPolicy, RandomPolicy, run_episodes, summarize

LEFT = compose(LAT_LEFT, LON_MAINTAIN)


def test_registered_and_check_env():
    env = gym.make(gitsr.MERGE_ENV_ID)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_rows_are_the_main_lanes_plus_the_ramp(make_merge_env):
    env = make_merge_env(n_lanes=2, n_hdvs=4)
    assert env.observation_space["agent_grid"].shape == (4, 3, 51)  # 2 main lanes + the ramp row
    assert env.observation_space["features"].shape == (8, 4 + 2 * 3)
    road = env.network
    assert road.merge_x == 150.0 and road.accel_end == pytest.approx(250.0, abs=1.0)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)


def hand_made(env, action_of_ramp_cav):
    obs, info = env.reset(options={"departures": [Departure("cav", 0, lane=0, x=170.0, speed=15.0),
                                                  Departure("cav", 2, lane=2, x=100.0, speed=15.0)]})
    trace = []
    for t in range(120):
        actions = np.full(4, KEEP)
        actions[0] = action_of_ramp_cav(t, obs)
        obs, reward, terminated, truncated, info = env.step(actions)
        trace.append((obs, reward, info))
        if terminated or truncated:
            return trace, terminated
    raise AssertionError("the episode did not end")


def test_a_ramp_cav_that_never_merges_fails_at_the_lane_end_and_does_not_stall(make_merge_env):
    env = make_merge_env(n_hdvs=0)
    trace, terminated = hand_made(env, lambda t, obs: KEEP)
    assert terminated
    status = trace[-1][2]["cav_status"]
    assert status[0] == CavStatus.LEFT_END and status[2] == CavStatus.EXITED  # the main-road CAV reached the end
    assert [s for *_, info in trace for s in [info["reward_merge"]] if s] == []
    assert trace[-1][2]["metrics"]["success_rate"] == 0.5
    # it was removed within a step of reaching the end of the acceleration lane (~80 m at 15 m/s: ~11 steps)
    failed_at = next(t for t, (_, _, info) in enumerate(trace) if info["cav_status"][0] == CavStatus.LEFT_END)
    assert failed_at <= 12


def test_a_ramp_cav_that_changes_left_merges_once_and_reaches_the_end(make_merge_env):
    env = make_merge_env(n_hdvs=0)
    trace, terminated = hand_made(env, lambda t, obs: LEFT if t == 1 else KEEP)
    assert terminated and trace[-1][2]["cav_status"][0] == CavStatus.EXITED
    merges = [info["reward_merge"] for *_, info in trace]
    assert sum(merges) == 1.0 and merges[1] == 1.0  # in the step of the change (it happens within the step): once
    rows = [obs["features"][0, 2] - 1 for obs, *_ in trace[:2]]
    assert rows[0] == 0  # row 0 (lane feature 1) before the change
    assert trace[-1][2]["metrics"]["success_rate"] == 1.0
    assert trace[1][1] == pytest.approx(3 * trace[1][2]["reward_speed"] + 5 * 1.0)  # 3 R_speed + 9 R_coll + 5 R_merge
    assert trace[1][0]["features"][0, 2] == 2  # now in main lane 0: row 1
    # each CAV's own reward: 3 v_i / v_max (features column 1) while on the road, and 5 for its own merge
    for t, (obs, _, info) in enumerate(trace):
        speed = np.where(obs["agent_mask"].astype(bool), obs["features"][:4, 1], 0.0)
        np.testing.assert_allclose(info["cav_reward"], 3 * speed + 5 * np.array([merges[t], 0, 0, 0]), atol=1e-5)


def test_a_ramp_vehicle_is_seen_in_row_0_by_a_main_road_cav(make_merge_env):
    env = make_merge_env(n_hdvs=1, n_ramp_hdvs=1)
    obs, _ = env.reset(options={"departures": [Departure("cav", 2, lane=1, x=130.0, speed=10.0),
                                               Departure("hdv", 0, lane=0, x=120.0, speed=10.0)]})
    grid = obs["agent_grid"][2]
    assert grid[1, 25] > 0  # itself, main lane 0
    assert grid[0].sum() > 0  # the HDV on the ramp, 10 m behind, in row 0
    assert obs["features"][4, 2] == 1  # the HDV's lane feature: row 0 + 1


def test_sumo_native_succeeds_and_random_does_not(make_merge_env):
    sumo = make_merge_env(cav_control="sumo")
    native = summarize(run_episodes(sumo, KeepPolicy(4), range(6)))
    sumo.close()
    agent = make_merge_env()
    random = summarize(run_episodes(agent, RandomPolicy(4, 0), range(6)))
    assert native["success_rate"]["mean"] == 1.0 and native["collisions"]["mean"] == 0.0
    assert random["success_rate"]["mean"] < 0.5


def test_same_seed_same_episode(make_merge_env):
    env = make_merge_env()

    def episode():
        rng = np.random.default_rng(3)
        obs, _ = env.reset(seed=9)
        out = [obs]
        while True:
            obs, r, term, trunc, info = env.step(rng.integers(0, 9, 4))
            out.append((obs, r))
            if term or trunc:
                return out, info["metrics"]

    (a, ma), (b, mb) = episode(), episode()
    assert ma == mb and len(a) == len(b)
    for x, y in zip(a[1:], b[1:]):
        assert x[1] == y[1] and all((x[0][k] == y[0][k]).all() for k in x[0])


@pytest.mark.parametrize("kwargs, match", [
    ({"n_ramp_cavs": 5}, "n_ramp_cavs must be in 0..n_cavs=4"),
    ({"n_ramp_hdvs": 11}, "n_ramp_hdvs"),
    ({"n_lanes": 2.5}, "n_lanes must be an integer"),
    ({"merge_x": 50.0}, "the ramp"),
    ({"accel_length": 300.0}, "acceleration lane end"),
    ({"sumo_args": ["--step-length", "1"]}, "sumo_args may not set"),
])
def test_bad_arguments_are_named(make_merge_env, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_merge_env(**kwargs)


@pytest.mark.parametrize("dep, match", [
    (Departure("cav", 0, lane=4), "lane 4 out of range 0..3"),
    (Departure("cav", 0, lane=0, x=20.0), "off the road"),
    (Departure("cav", 0, lane=0, x=245.0), "off the road"),
    (Departure("cav", 0, lane=1, x=148.0), "inside the junction between main0 and main1"),
    (Departure("cav", 0, lane=0, x=149.0), "inside the merge junction"),
])
def test_bad_departures_are_named(make_merge_env, dep, match):
    env = make_merge_env()
    with pytest.raises(ValueError, match=match):
        env.reset(options={"departures": [dep]})


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs /proc")
def test_resets_do_not_grow_memory(make_merge_env):
    env = make_merge_env()
    for seed in range(30):
        env.reset(seed=seed)
    before = rss_mib()
    for seed in range(500):
        env.reset(seed=seed)
    assert rss_mib() - before < 20.0


def test_render_draws_the_ramp(make_merge_env):
    env = make_merge_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 5


def test_with_sumo_safety_a_ramp_cav_that_never_merges_still_ends(make_merge_env):
    env = make_merge_env(n_hdvs=0, cav_safety="sumo")
    trace, terminated = hand_made(env, lambda t, obs: KEEP)
    assert terminated and trace[-1][2]["cav_status"][0] == CavStatus.LEFT_END


def test_a_ramp_cav_placed_on_the_main_road_is_never_paid_a_merge(make_merge_env):
    # it has no merge to make: before, it was paid R_merge in its first step
    env = make_merge_env(n_hdvs=0)
    env.reset(options={"departures": [Departure("cav", 0, lane=2, x=60.0, speed=15.0)]})
    assert env.n_ramp_cavs >= 1
    merges, own = [], []
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(np.full(4, KEEP))
        merges.append(info["reward_merge"])
        own.append(info["cav_reward"][0] - 3 * info["reward_speed"])  # its own reward less its speed term
        if terminated or truncated:
            break
    assert terminated and info["cav_status"][0] == CavStatus.EXITED
    assert merges == [0.0] * len(merges)
    np.testing.assert_allclose(own, 0.0, atol=1e-9)
    # nor when it steers onto the acceleration lane and back to the main road
    env.reset(options={"departures": [Departure("cav", 0, lane=1, x=160.0, speed=10.0)]})
    right, left = compose(LAT_RIGHT, LON_MAINTAIN), LEFT
    rows, paid = [], []
    for a in (right, left, KEEP):
        obs, _, _, _, info = env.step(np.array([a, KEEP, KEEP, KEEP]))
        rows.append(env.sumo.vehicle.getLaneIndex("cav0"))
        paid.append(info["reward_merge"])
    assert rows == [0, 1, 1] and paid == [0.0, 0.0, 0.0]  # SUMO's lanes: the acceleration lane, then back


def test_overlapping_hand_made_departures_are_refused_and_delayed_ones_said(make_merge_env):
    env = make_merge_env(n_hdvs=1, n_ramp_hdvs=0)
    with pytest.raises(ValueError, match="overlap: they depart in the same step in one lane"):
        env.reset(options={"departures": [Departure("cav", 2, lane=1, x=60.0), Departure("hdv", 0, lane=1, x=62.0)]})
    with pytest.raises(ValueError, match="overlap"):  # both at the ramp's start
        env.reset(options={"departures": [Departure("cav", 0, lane=0), Departure("hdv", 0, lane=0)]})
    with pytest.raises(ValueError, match="overlap"):  # 0.6 s and 0.9 s: SUMO inserts both at 1.0 s
        env.reset(options={"departures": [Departure("cav", 2, lane=1, x=60.0, time=0.6),
                                          Departure("hdv", 0, lane=1, x=62.0, time=0.9)]})
    # 0.9 s and 1.1 s: inserted at 1.0 s and 1.5 s, one after the other: not refused
    env.reset(options={"departures": [Departure("cav", 2, lane=1, x=90.0, time=0.9),
                                      Departure("hdv", 0, lane=1, x=92.0, time=1.1)]})
    # 8 m apart: no overlap, but SUMO delays the slower HDV ahead (the CAV behind could not brake for it in
    # time): said, not silent
    with pytest.warns(RuntimeWarning, match=r"SUMO delayed hdv0's departure"):
        env.reset(options={"departures": [Departure("cav", 2, lane=1, x=50.0), Departure("hdv", 0, lane=1, x=58.0)]})
        for _ in range(3):
            env.step(np.full(4, KEEP))
    # apart in time or lane: accepted, no warning
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        env.reset(options={"departures": [Departure("cav", 2, lane=1, x=60.0), Departure("hdv", 0, lane=2, x=60.0)]})
        for _ in range(3):
            env.step(np.full(4, KEEP))
