"""Potential-based route shaping (TaskConfig.w_route): the potential on hand-built scenes of both tasks, and in a
real episode the shaped reward is route_gamma * Phi(s') - Phi(s) per CAV, summing to the potentials' ends. Without
their weights, both shaping terms (route and progress) are reported and not summed."""

import numpy as np
import pytest

import gitsr
from gitsr.envs import make
from gitsr.testing import place_cavs
from gitsr.envs.actions import LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_DECELERATE, LON_MAINTAIN, compose
from gitsr.envs.sumo import Departure
from gitsr.envs.tracker import DRIVING, EXITED


def scene(env, rows):
    """rows: (slot, x, lane) of the CAVs on the road; the others are not."""
    place_cavs(env, rows)
    return env.route_potential()


def test_the_off_ramp_potential_counts_the_lanes_to_lane_0_near_the_cavs_own_diverge(make_env):
    env = make_env(cav_exits=[1, 1, 2, 1], route_horizon=200.0)  # exits at 250 and 370 m, 3 lanes
    phi = scene(env, [(0, 150.0, 2), (1, 200.0, 0), (2, 100.0, 1)])
    # CAV 0: 2 lanes, 100 m before 250 (half the horizon); CAV 1 in lane 0; CAV 2 is 270 m before 370, beyond
    # the horizon; CAV 3 not on the road
    assert phi.tolist() == [pytest.approx(-1.0), 0.0, 0.0, 0.0]
    phi = scene(env, [(0, 260.0, 0), (2, 300.0, 1)])
    # CAV 0 past its diverge, in lane 0 or not: nothing can be mended, the most lanes at full weight
    assert phi.tolist() == [pytest.approx(-2.0), 0.0, pytest.approx(-(1 - 70 / 200)), 0.0]


def test_the_merge_potential_is_one_lane_for_a_ramp_cav_still_in_the_acceleration_lane(make_merge_env):
    env = make_merge_env(n_cavs=4, route_horizon=100.0)  # CAVs 0, 1 start on the ramp
    end = env.network.accel_end
    phi = scene(env, [(0, end - 25.0, 0), (1, end - 25.0, 1), (2, end - 25.0, 1), (3, end - 50.0, 0)])
    # CAV 1 merged; CAV 2 is a main-road CAV in the main road; CAV 3 is one that changed onto the acceleration
    # lane: it has the lane back to cross before that lane ends, as a ramp CAV has
    assert phi.tolist() == [pytest.approx(-0.75), 0.0, 0.0, pytest.approx(-0.5)]


@pytest.mark.parametrize("env_id", [gitsr.ENV_ID, gitsr.MERGE_ENV_ID])
def test_the_shaped_reward_of_an_episode_is_the_potential_difference(env_id, tmp_path):
    env = make(env_id, w_route=2.0, route_gamma=0.9, network_cache=tmp_path)
    try:
        env.reset(seed=3)
        env.action_space.seed(0)
        before, first, discounted, g, moved = env._potential.copy(), env._potential.copy(), 0.0, 1.0, False
        while True:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            phi = info["route_potential"]
            shaped = 0.9 * phi - before
            assert info["reward_route"] == pytest.approx(shaped.sum())
            assert reward == pytest.approx(2.0 * shaped.sum() + sum(
                w * info[f"reward_{t}"] for t, w in env.reward.weights.items() if t != "route"))
            assert (phi[info["cav_status"] != DRIVING] == 0).all()  # only CAVs on the road have a potential
            moved |= bool((phi != 0).any())
            discounted += g * shaped.sum()
            g *= 0.9
            before = phi
            if terminated or truncated:
                break
        assert moved, "no CAV ever had a lane to cross: the episode tested nothing"
        assert discounted == pytest.approx(g * before.sum() - first.sum())  # it telescopes
    finally:
        env.close()


@pytest.mark.parametrize("term", ["route", "progress"])
def test_without_a_weight_a_shaping_term_is_reported_and_not_summed(make_env, term):
    """w_route and w_progress default to 0: the term is in info on every step (computed: it is not 0 once the CAVs
    drive on, within 20 steps) and the reward is the weighted sum of the other terms alone. The route horizon spans
    the road, so a CAV outside lane 0 has a route potential from its first step on it."""
    env = make_env(route_horizon=1000.0)
    env.reset(seed=0)
    assert term not in env.reward.weights
    seen = []
    for _ in range(20):
        _, reward, *_, info = env.step(np.full(env.n_cavs, 4))
        assert reward == pytest.approx(sum(w * info[f"reward_{t}"] for t, w in env.reward.weights.items()))
        seen.append(info[f"reward_{term}"])
    assert any(v != 0.0 for v in seen), seen


def test_the_success_term_is_every_tasks(make_merge_env):
    """w_success pays each CAV that succeeds by its task's own rule: on the merge task, reaching the road's end."""
    env = make_merge_env(n_cavs=2, n_hdvs=0, w_success=50.0, cav_control="sumo")
    env.reset(seed=1)
    paid, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, info = env.step(np.full(env.n_cavs, 4))
        assert reward == pytest.approx(sum(w * info[f"reward_{t}"] for t, w in env.reward.weights.items()))
        paid += info["reward_success"]
        done = terminated or truncated
    assert env.reward.weights["success"] == 50.0
    assert paid == info["metrics"]["success_rate"] * env.n_cavs and paid > 0


def test_the_route_observation_is_the_lanes_and_distance_left_on_hand_built_scenes(make_env, make_merge_env):
    env = make_env(cav_exits=[1, 1, 2, 1], route_observation=True)  # exits at 250 and 370 m, 3 lanes, road 400 m
    scene(env, [(0, 150.0, 2), (1, 200.0, 0), (2, 380.0, 1)])
    route = env.route_observation()
    assert route.dtype == np.float32 and route.shape == (4, 2)
    # CAV 0: 2 lanes of the 2 there can be, 100 m of 400 left; CAV 1: in lane 0, 50 m left; CAV 2 past its
    # diverge: the most lanes, no distance left; CAV 3 not on the road
    assert route.tolist() == [pytest.approx([1.0, 0.25]), pytest.approx([0.0, 0.125]), pytest.approx([1.0, 0.0]),
                              [0.0, 0.0]]
    merge = make_merge_env(n_cavs=4, route_observation=True)  # CAVs 0, 1 start on the ramp
    end = merge.network.accel_end
    scene(merge, [(0, end - 40.0, 0), (2, end - 40.0, 1)])
    route = merge.route_observation()
    length = merge.config.road_length
    # a ramp CAV before the end of the acceleration lane: one lane; a main-road CAV: none; both 40 m before that end
    assert route.tolist() == [pytest.approx([1 / (merge.network.n_lanes - 1), 40.0 / length]), [0.0, 0.0],
                              pytest.approx([0.0, 40.0 / length]), [0.0, 0.0]]


@pytest.mark.parametrize("env_id", [gitsr.ENV_ID, gitsr.MERGE_ENV_ID])
def test_the_route_observation_is_in_its_space_through_an_episode(env_id):
    env = make(env_id, route_observation=True, max_episode_steps=30)
    try:
        obs, _ = env.reset(seed=3)
        assert "route" not in make(env_id).observation_space.spaces  # off by default: the paper's observation
        seen = []
        for _ in range(30):
            assert env.observation_space.contains(obs)
            seen.append(obs["route"].copy())
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                break
        assert np.any(np.stack(seen) > 0)  # it carries something
    finally:
        env.close()


def masked_changes(env, rows):
    """The lane changes route_mask takes away on a hand-built scene (rows as :func:`scene`): per CAV the lateral
    parts (left, right) whose every action it masks."""
    scene(env, rows)
    mask = np.ones((env.n_cavs, 9), np.int8)
    env._mask_route(mask)
    blocked = ~mask.reshape(env.n_cavs, 3, 3).any(axis=2)  # (n_cavs, lat): all three lon parts masked
    assert not blocked[:, LAT_KEEP].any()
    return [[name for name, lat in (("left", LAT_LEFT), ("right", LAT_RIGHT)) if blocked[i, lat]]
            for i in range(env.n_cavs)]


def test_the_route_mask_takes_changes_away_from_the_goal_lane_near_where_it_is_needed(make_env, make_merge_env):
    env = make_env(cav_exits=[1, 1, 2, 1], route_horizon=200.0, action_mask=True, route_mask=True)
    # CAV 0: lane 1, 100 m before exit 1: left adds a lane, right takes one away; CAV 1: lane 0, 50 m before it;
    # CAV 2: 270 m before exit 2, beyond the horizon; CAV 3: past its diverge (no change mends or harms it)
    assert masked_changes(env, [(0, 150.0, 1), (1, 200.0, 0), (2, 100.0, 1), (3, 260.0, 1)]) == [
        ["left"], ["left"], [], []]
    merge = make_merge_env(n_cavs=4, route_horizon=200.0, action_mask=True, route_mask=True)  # CAVs 0, 1 ramp
    end = merge.network.accel_end
    # a ramp CAV in the acceleration lane may merge; a ramp CAV merged and a main-road CAV beside the
    # acceleration lane may not change onto it; a main-road CAV already on it may leave it (no row lies right of
    # row 0: the action mask's own rule 1 takes that change away)
    assert masked_changes(merge, [(0, end - 40.0, 0), (1, end - 40.0, 1), (2, end - 60.0, 1), (3, end - 60.0, 0)]) == [
        [], ["right"], ["right"], []]


def test_the_route_mask_needs_the_action_mask():
    with pytest.raises(ValueError, match="route_mask=True .* needs action_mask=True"):
        make(gitsr.MERGE_ENV_ID, route_mask=True)
    with pytest.raises(ValueError, match="route_mask must be true or false"):
        make(gitsr.MERGE_ENV_ID, action_mask=True, route_mask="yes")


def committed(env, rows, mask=None):
    """The actions route_commit leaves each CAV on a hand-built scene (rows as :func:`scene`), from ``mask``
    (default all allowed): per CAV the sorted (lateral, longitudinal) names of the allowed ones, or "all"."""
    scene(env, rows)
    mask = np.ones((env.n_cavs, 9), np.int8) if mask is None else mask.copy()
    env._commit_route(mask)
    lat_names, lon_names = {LAT_KEEP: "keep", LAT_LEFT: "left", LAT_RIGHT: "right"}, ["acc", "maintain", "dec"]
    out = []
    for i in range(env.n_cavs):
        allowed = [f"{lat_names[a // 3]} {lon_names[a % 3]}" for a in np.flatnonzero(mask[i])]
        out.append("all" if len(allowed) == 9 else sorted(allowed))
    return out


def test_route_commit_leaves_only_changes_toward_the_goal_lane_or_braking_where_the_distance_runs_short(
        make_env, make_merge_env):
    assert (LON_MAINTAIN, LON_DECELERATE) == (1, 2)  # the names committed() gives
    env = make_env(cav_exits=[1, 1, 1, 2], action_mask=True, route_commit=60.0)  # exits at 250 and 370 m
    toward_right = ["keep dec", "right acc", "right dec", "right maintain"]
    # CAV 0: 2 lanes to cross 100 m before exit 1 (< 120 m): commits; CAV 1: 1 lane, 100 m (>= 60 m): not yet;
    # CAV 2: in lane 0 (nothing to cross); CAV 3: 1 lane, 50 m before exit 2: commits
    assert committed(env, [(0, 150.0, 2), (1, 150.0, 1), (2, 240.0, 0), (3, 320.0, 1)]) == [
        toward_right, "all", "all", toward_right]
    # past its diverge nothing can be mended: no change takes a lane away, the mask is unchanged
    assert committed(env, [(0, 260.0, 1)])[0] == "all"
    # no change toward the goal allowed (an unsafe gap): the mask is left as it is, keep lane included
    unsafe = np.ones((4, 9), np.int8)
    unsafe[0, [compose(LAT_RIGHT, lon) for lon in range(3)]] = 0
    assert committed(env, [(0, 150.0, 2)], unsafe)[0] == sorted(
        f"{lat} {lon}" for lat in ("keep", "left") for lon in ("acc", "maintain", "dec"))
    # only the slowest change toward the goal allowed: that one, and keep lane braking
    slow = unsafe.copy()
    slow[0, compose(LAT_RIGHT, LON_DECELERATE)] = 1
    assert committed(env, [(0, 150.0, 2)], slow)[0] == ["keep dec", "right dec"]
    merge = make_merge_env(n_cavs=4, action_mask=True, route_commit=60.0)  # CAVs 0, 1 start on the ramp
    end = merge.network.accel_end
    toward_left = ["keep dec", "left acc", "left dec", "left maintain"]
    # ramp CAVs in the acceleration lane 40 m and 80 m before its end; a main-road CAV on it 30 m before; one beside
    assert committed(merge, [(0, end - 40.0, 0), (1, end - 80.0, 0), (2, end - 30.0, 0), (3, end - 30.0, 1)]) == [
        toward_left, "all", toward_left, "all"]
    # a change to a row that does not exist (right of row 0) takes no lane away, whatever the mask given says
    assert committed(merge, [(0, end - 40.0, 0)])[0] == toward_left


@pytest.mark.parametrize("route_commit", [60.0, 0.0])
def test_with_route_commit_a_cav_that_keeps_its_lane_where_allowed_reaches_its_ramp(make_env, route_commit):
    # exit-1 CAVs in lane 2 that keep their lane and speed whenever the mask allows it, else change right:
    # SUMO's own lane index says where they are after each step; off (0) they never leave lane 2 and miss exit 1
    env = make_env(n_hdvs=0, cav_exits=[1, 1, 2, 2], action_mask=True, route_commit=route_commit)
    obs, _ = env.reset(options={"departures": [Departure("cav", 0, lane=2, x=20.0, speed=10.0),
                                               Departure("cav", 1, lane=2, x=60.0, speed=10.0)]})
    keep, right = compose(LAT_KEEP, LON_MAINTAIN), compose(LAT_RIGHT, LON_MAINTAIN)
    seen: dict[str, set[int]] = {"cav0": set(), "cav1": set()}
    for _ in range(80):
        mask = obs["action_mask"]
        action = np.where(mask[:, keep] > 0, keep, np.where(mask[:, right] > 0, right, compose(LAT_KEEP, LON_DECELERATE)))
        obs, _, terminated, truncated, info = env.step(action)
        for vid in seen:
            if vid in env.sumo.vehicle.getIDList() and env.sumo.vehicle.getRoadID(vid).startswith("main"):
                seen[vid].add(env.sumo.vehicle.getLaneIndex(vid))
        if terminated or truncated:
            break
    status = info["cav_status"][:2].tolist()
    if route_commit:
        assert all(0 in lanes for lanes in seen.values()), seen  # both reached lane 0 on the main road
        assert status == [EXITED, EXITED]  # on their own ramp
    else:
        assert seen == {"cav0": {2}, "cav1": {2}} and EXITED not in status


def test_route_commit_needs_the_action_mask_and_a_distance():
    with pytest.raises(ValueError, match="route_commit=50.0 masks actions .* needs action_mask=True"):
        make(gitsr.ENV_ID, route_commit=50.0)
    with pytest.raises(ValueError, match="route_commit"):
        make(gitsr.ENV_ID, action_mask=True, route_commit=-1.0)
    with pytest.raises(ValueError, match="route_commit"):
        make(gitsr.ENV_ID, action_mask=True, route_commit=float("nan"))


@pytest.mark.parametrize("route_mask", [True, False])
def test_with_the_route_mask_and_the_shield_no_main_road_cav_drives_onto_the_acceleration_lane(make_merge_env,
                                                                                          route_mask):
    # main-road CAVs that steer right at every step: SUMO's own lane index says where they are after each step
    env = make_merge_env(n_hdvs=0, action_mask=True, route_mask=route_mask, cav_safety="shield")
    env.reset(options={"departures": [Departure("cav", 2, lane=1, x=160.0, speed=10.0),
                                      Departure("cav", 3, lane=2, x=160.0, speed=10.0)]})
    assert env.n_ramp_cavs == 2  # CAVs 2 and 3 are main-road CAVs
    right = compose(LAT_RIGHT, LON_MAINTAIN)
    lanes = []
    for _ in range(12):
        _, _, terminated, truncated, _ = env.step(np.full(4, right))
        lanes += [env.sumo.vehicle.getLaneID(v) for v in ("cav2", "cav3") if v in env.sumo.vehicle.getIDList()]
        if terminated or truncated:
            break
    assert {"main1_1", "main1_2"} & set(lanes)  # they drove the edge of the acceleration lane
    assert ("main1_0" in lanes) is not route_mask  # SUMO's lane 0 of that edge is the acceleration lane
