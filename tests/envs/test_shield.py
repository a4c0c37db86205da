"""The joint-action shield: its rules on hand-built scenes, and fewer collisions on SUMO."""

import numpy as np
import pytest

from gitsr.envs.actions import LANE_CHANGE, compose, split
from gitsr.envs.masking import action_mask
from gitsr.envs.observation import VehicleState
from gitsr.testing import scene
from gitsr.envs.shield import fallback_order, pair_safe, priority_order, shield

L_, K_, R_ = 0, 1, 2  # lat: left, keep, right
ACC, KEEPV, DEC = 0, 1, 2  # lon
DT, ACCEL, DECEL, VMAX = 0.5, 3.0, 3.0, 25.0


def run_shield(state, n_cavs, actions, can_change=None, mask=None):
    if can_change is None:
        can_change = np.ones((n_cavs, 3), bool)
    executed, replaced = shield(state, n_cavs, np.array(actions), can_change, DT, ACCEL, DECEL, VMAX, mask=mask)
    assert executed.dtype == np.int64 and executed.shape == (n_cavs,)
    assert replaced.dtype == bool and replaced.shape == (n_cavs,)
    return executed.tolist(), replaced.tolist()


def predicted(state, k, a):
    """(lane before, lane after, x', v') of vehicle ``k`` taking action ``a`` (the module's prediction)."""
    lat, lon = split(a)
    v = min(max(state.v[k] + (ACCEL * DT, 0.0, -DECEL * DT)[lon], 0.0), VMAX)
    return int(state.lane[k]), int(state.lane[k]) + LANE_CHANGE[lat], state.x[k] + v * DT, v


def test_two_cavs_beside_each_other_changing_into_one_lane_the_priority_one_changes():
    # CAVs level at x=100 in lanes 0 and 2, both change into lane 1: each change is safe alone
    s = scene((100.0, 20.0, 0), (100.0, 20.0, 2))
    both = [compose(L_, KEEPV), compose(R_, KEEPV)]
    assert action_mask(s, 2, np.ones((2, 3), bool), DT, ACCEL, DECEL, VMAX)[[0, 1], both].all()
    # a tie in x: the lower slot first; the other's (right, decelerate) still overlaps it, so it keeps lane
    assert run_shield(s, 2, both) == ([compose(L_, KEEPV), compose(K_, KEEPV)], [False, True])


def test_the_cav_furthest_ahead_decides_first():
    # now slot 1 is 1 m ahead: it changes, slot 0 keeps its lane
    s = scene((100.0, 20.0, 0), (101.0, 20.0, 2))
    assert run_shield(s, 2, [compose(L_, KEEPV), compose(R_, KEEPV)]) == (
        [compose(K_, KEEPV), compose(R_, KEEPV)], [True, False])
    # the order itself: by x descending, ties by slot; absent CAVs and HDVs are not in it
    s = scene((50.0, 0.0, 0), (80.0, 0.0, 1), (80.0, 0.0, 2), (10.0, 0.0, 0), (90.0, 0.0, 1), (200.0, 0.0, 0))
    s.present[4] = False
    assert priority_order(s, 5).tolist() == [1, 2, 0, 3]


def test_a_cav_into_the_gap_another_cav_is_leaving_into():
    # CAV 0 leaves lane 1 for lane 2 at x=120; CAV 1, 20 m behind it in lane 1, changes left and accelerates:
    # after the step CAV 0's back is at 130 - 5 = 125, CAV 1's front at 100 + 21.5 * 0.5 = 110.75, a gap of
    # 14.25 m where 2 + 21.5 * 0.5 + (21.5^2 - 20^2) / 6 = 23.1 m are needed. Maintaining: 15 >= 2 + 10.
    s = scene((120.0, 20.0, 1), (100.0, 20.0, 1))
    assert run_shield(s, 2, [compose(L_, KEEPV), compose(L_, ACC)]) == (
        [compose(L_, KEEPV), compose(L_, KEEPV)], [False, True])
    # alone (CAV 0 keeps its lane) the change is the mask's business only, and kept
    assert run_shield(s, 2, [compose(K_, KEEPV), compose(L_, ACC)]) == (
        [compose(K_, KEEPV), compose(L_, ACC)], [False, False])


def test_a_cav_keeping_its_lane_behind_a_cav_that_brakes():
    # the mask assumes the leader keeps its speed; the shield knows CAV 0 brakes to 18.5
    s = scene((130.0, 20.0, 1), (100.0, 20.0, 1))
    assert run_shield(s, 2, [compose(K_, KEEPV), compose(K_, ACC)])[1] == [False, False]
    executed, replaced = run_shield(s, 2, [compose(K_, DEC), compose(K_, ACC)])
    assert executed == [compose(K_, DEC), compose(K_, KEEPV)] and replaced == [False, True]


def test_crossing_changes_are_judged_as_one_lane():
    # CAV 0 changes lane 1 -> 2 while CAV 1 changes 2 -> 1 beside it; the mask would refuse both already,
    # so here it allows everything and the shield's own rule 2b is seen alone
    # (it refuses what keeping the lane with the same speed would refuse: here everything, so CAV 1 brakes)
    s = scene((100.0, 20.0, 1), (98.0, 20.0, 2))
    everything = np.ones((2, 9), np.int8)
    assert run_shield(s, 2, [compose(L_, KEEPV), compose(R_, KEEPV)], mask=everything) == (
        [compose(L_, KEEPV), compose(K_, DEC)], [False, True])
    # CAV 1 changing away from the lane CAV 0 enters (2 -> 3) does not cross it
    s = scene((100.0, 20.0, 1), (98.0, 20.0, 2))
    assert run_shield(s, 2, [compose(L_, KEEPV), compose(L_, KEEPV)], mask=everything)[1] == [False, False]


def test_a_change_beside_an_hdv_two_lanes_over_is_refused():
    # CAV in lane 2 changes right into lane 1; an HDV in lane 0 beside it may change into lane 1 too
    s = scene((100.0, 20.0, 2), (101.0, 20.0, 0))
    assert run_shield(s, 1, [compose(R_, KEEPV)]) == ([compose(K_, KEEPV)], [True])
    # far from it (60 m ahead), or on the other side of the CAV, it blocks nothing
    s = scene((100.0, 20.0, 2), (160.0, 20.0, 0))
    assert run_shield(s, 1, [compose(R_, KEEPV)]) == ([compose(R_, KEEPV)], [False])
    s = scene((100.0, 20.0, 1), (101.0, 20.0, 3))
    assert run_shield(s, 1, [compose(R_, KEEPV)]) == ([compose(R_, KEEPV)], [False])


@pytest.mark.parametrize("hdv_x, cut_in, kept", [
    (101.0, "all", False), (101.0, "ahead", False), (101.0, "none", True),  # 1 m ahead of the CAV's front
    (99.0, "all", False), (99.0, "ahead", True), (99.0, "none", True),  # 1 m behind: SUMO decides it after the CAV
])
def test_rule_2c_counts_the_hdvs_two_lanes_over_it_is_told_to(hdv_x, cut_in, kept):
    s = scene((100.0, 20.0, 2), (hdv_x, 20.0, 0))  # CAV in lane 2 changes right into lane 1
    executed, replaced = shield(s, 1, np.array([compose(R_, KEEPV)]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX,
                                hdv_cut_in=cut_in)
    assert executed.tolist() == [compose(R_, KEEPV) if kept else compose(K_, KEEPV)] and replaced.tolist() == [not kept]


@pytest.mark.parametrize("change, cut_in, kept", [
    # CAV in lane 2 changing right into lane 1, an HDV 1 m ahead in lane 0: a cut-in to the left, counted by both
    ("right", "ahead", False), ("right", "ahead_left", False),
    # CAV in lane 1 changing left into lane 2, an HDV 1 m ahead in lane 3: a cut-in to the right, only by "ahead"
    ("left", "ahead", False), ("left", "ahead_left", True),
])
def test_ahead_left_counts_only_the_hdvs_that_would_cut_in_to_the_left(change, cut_in, kept):
    lat, cav_lane, hdv_lane = (R_, 2, 0) if change == "right" else (L_, 1, 3)
    s = scene((100.0, 20.0, cav_lane), (101.0, 20.0, hdv_lane))
    executed, replaced = shield(s, 1, np.array([compose(lat, KEEPV)]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX,
                                hdv_cut_in=cut_in)
    assert executed.tolist() == [compose(lat, KEEPV) if kept else compose(K_, KEEPV)] and replaced.tolist() == [not kept]


def test_without_rule_2c_the_target_lane_still_blocks_a_change():
    s = scene((100.0, 20.0, 2), (101.0, 20.0, 1))  # beside it in the target lane: the mask refuses the change
    executed, _ = shield(s, 1, np.array([compose(R_, KEEPV)]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX,
                         hdv_cut_in="none")
    assert executed.tolist() == [compose(K_, KEEPV)]
    with pytest.raises(ValueError, match="hdv_cut_in must be one of \\['all', 'ahead', 'ahead_left', 'none'\\], got True"):
        shield(s, 1, np.array([0]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX, hdv_cut_in=True)


def test_the_shield_judges_a_change_by_the_follower_rule_it_is_given():
    # a follower at 15 m/s 15 m behind (after the step) a CAV at 20 m/s: IDM's secure gap is 2.5 + 15 - 15 * 5 /
    # (2 * sqrt(2.6 * 4.5)) = 6.5 m, the braking rule's 2 + 15 = 17 m
    x_f = 100.0 - 5.0 + 20.0 * DT - 15.0 * DT - 15.0
    s = scene((100.0, 20.0, 1), (x_f, 15.0, 2))
    left = compose(L_, KEEPV)
    kept, _ = shield(s, 1, np.array([left]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX, follower_gap="idm")
    refused, _ = shield(s, 1, np.array([left]), np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX)
    assert kept.tolist() == [left] and refused.tolist() != [left]


def test_fallback_order():
    assert fallback_order(compose(L_, ACC)) == [compose(L_, ACC), compose(L_, KEEPV), compose(L_, DEC),
                                                compose(K_, ACC), compose(K_, KEEPV), compose(K_, DEC)]
    assert fallback_order(compose(R_, DEC)) == [compose(R_, DEC), compose(K_, DEC)]
    assert fallback_order(compose(K_, ACC)) == [compose(K_, ACC), compose(K_, KEEPV), compose(K_, DEC)]
    assert fallback_order(compose(K_, DEC)) == [compose(K_, DEC)]


def test_fallback_picks_the_first_safe_action_and_keep_decelerate_last_whatever_it_is():
    # CAV 0 (10 m/s) changes right into lane 1, braking, 42.5 m ahead of CAV 1 (15 m/s): the mask lets it (a
    # follower at constant speed has room), but CAV 1 may then neither accelerate (gap after the step 33.5 m,
    # 43.6 needed) nor maintain (34.25 m, 34.96 needed): it decelerates (35 m, 27.1 needed)
    s = scene((142.5, 10.0, 2), (100.0, 15.0, 1))
    executed, replaced = run_shield(s, 2, [compose(R_, DEC), compose(K_, ACC)])
    assert executed == [compose(R_, DEC), compose(K_, DEC)] and replaced == [False, True]
    assert pair_safe(*predicted(s, 0, executed[0])[2:], 5.0, *predicted(s, 1, executed[1])[2:], 5.0, DT, DECEL)
    assert not pair_safe(*predicted(s, 0, executed[0])[2:], 5.0, *predicted(s, 1, compose(K_, KEEPV))[2:], 5.0,
                         DT, DECEL)
    # boxed in behind a stopped CAV: nothing passes, keep lane and decelerate is executed anyway
    s = scene((106.0, 0.0, 1), (100.0, 20.0, 1))
    assert run_shield(s, 2, [compose(K_, KEEPV), compose(K_, ACC)], mask=np.ones((2, 9), np.int8)) == (
        [compose(K_, KEEPV), compose(K_, DEC)], [False, True])


def test_absent_cavs_keep_their_actions_and_block_nothing():
    s = scene((100.0, 20.0, 0), (100.0, 20.0, 2), (100.0, 20.0, 1))
    s.present[1] = False
    s.present[2] = False  # an absent HDV beside blocks nothing either
    assert run_shield(s, 2, [compose(L_, KEEPV), compose(R_, ACC)]) == (
        [compose(L_, KEEPV), compose(R_, ACC)], [False, False])
    s.present[0] = False
    assert run_shield(s, 2, [8, 0]) == ([8, 0], [False, False])


def test_a_safe_joint_action_is_returned_unchanged():
    s = scene((300.0, 20.0, 0), (200.0, 20.0, 2), (100.0, 15.0, 1), (20.0, 10.0, 1), (150.0, 20.0, 0))
    chosen = [compose(L_, ACC), compose(R_, KEEPV), compose(K_, ACC), compose(L_, DEC)]
    assert run_shield(s, 4, chosen) == (chosen, [False] * 4)


def test_bad_actions_are_refused():
    s = scene((100.0, 20.0, 0))
    with pytest.raises(ValueError, match="shape"):
        run_shield(s, 1, [4, 4])
    with pytest.raises(ValueError, match="0..8"):
        run_shield(s, 1, [9])


def random_scene(rng, n_cavs, n_hdvs, n_lanes=3):
    s = VehicleState.empty(n_cavs + n_hdvs)
    s.present[:] = rng.random(n_cavs + n_hdvs) < 0.9
    s.x[:] = rng.uniform(0.0, 150.0, n_cavs + n_hdvs)
    s.v[:] = np.where(rng.random(n_cavs + n_hdvs) < 0.1, 0.0, rng.uniform(0.0, VMAX, n_cavs + n_hdvs))
    s.lane[:] = rng.integers(0, n_lanes, n_cavs + n_hdvs)
    can = np.ones((n_cavs, 3), bool)
    can[:, L_] = s.lane[:n_cavs] < n_lanes - 1
    can[:, R_] = s.lane[:n_cavs] > 0
    can[rng.random(n_cavs) < 0.1, ::2] = False  # in a junction
    return s, can


def test_on_random_scenes_the_result_passes_the_mask_and_the_pair_rule_and_is_kept_as_it_is():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n_cavs = int(rng.integers(1, 6))
        s, can = random_scene(rng, n_cavs, int(rng.integers(0, 8)))
        chosen = rng.integers(0, 9, n_cavs)
        executed, replaced = shield(s, n_cavs, chosen, can, DT, ACCEL, DECEL, VMAX)
        mask = action_mask(s, n_cavs, can, DT, ACCEL, DECEL, VMAX)
        assert mask[np.arange(n_cavs), executed].all()
        assert (replaced == (executed != chosen)).all() and not replaced[~s.present[:n_cavs]].any()
        # executing the result again changes nothing
        again, replaced_again = shield(s, n_cavs, executed, can, DT, ACCEL, DECEL, VMAX)
        assert (again == executed).all() and not replaced_again.any()
        # every pair of CAVs in one lane after the step (or crossing) is safe, unless the later one
        # had nothing safe left and keeps lane and decelerates
        order = priority_order(s, n_cavs).tolist()
        for a, i in enumerate(order):
            for j in order[a + 1:]:
                fi, ti, xi, vi = predicted(s, i, executed[i])
                fj, tj, xj, vj = predicted(s, j, executed[j])
                if ti == tj or (fj != tj and fi == tj and ti == fj):
                    assert executed[j] == compose(K_, DEC) or pair_safe(xi, vi, 5.0, xj, vj, 5.0, DT, DECEL)


@pytest.mark.parametrize("task", ["offramp", "merge"])
def test_the_envs_shield_removes_the_collisions_of_random_allowed_actions(task, make_env, make_merge_env):
    # cav_safety="shield" against "off" on the same episodes: uniformly random allowed actions
    collisions = {}
    for safety in ("off", "shield"):
        env = (make_env if task == "offramp" else make_merge_env)(n_hdvs=2, action_mask=True, cav_safety=safety)
        total = 0
        for seed in range(3):
            rng = np.random.default_rng(seed)
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                allowed = obs["action_mask"].astype(bool)
                action = np.where(allowed, rng.random(allowed.shape), -1.0).argmax(-1)
                obs, _, term, trunc, info = env.step(action)
                done = term or trunc
                if safety == "shield":
                    executed, replaced = info["executed_action"], info["shield_replaced"]
                    assert allowed[np.arange(env.n_cavs), executed].all()  # what ran passes the mask
                    np.testing.assert_array_equal(executed[~replaced], action[~replaced])
                else:
                    assert "executed_action" not in info
            total += info["metrics"]["collisions"]
        env.close()
        collisions[safety] = total
    assert collisions["shield"] == 0 and collisions["off"] > 0, collisions


def test_the_envs_shield_without_a_mask_in_the_observation_judges_by_the_env_follower_rule(make_env):
    """``action_mask=False``: the shield computes its own mask, with the env's ``follower_gap``. Every CAV asks to
    change lanes each step; what the env executes is the shield's answer under "idm", which some step answers
    otherwise under "brake"."""
    env = make_env(cav_safety="shield", follower_gap="idm", n_hdvs=14)
    task = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    differed = 0
    for step in range(200):  # keep lane while the traffic departs, then ask for changes
        if step < 10:
            action = np.full(task.n_cavs, compose(K_, KEEPV))
        else:
            action = rng.choice([compose(lat, lon) for lat in (L_, R_) for lon in (ACC, KEEPV)], task.n_cavs)
        can_change = task._can_change()
        for i in np.flatnonzero(can_change[:, L_] | can_change[:, R_]):  # the env's junction rule (task._shield)
            if task.sumo.vehicle.getLanePosition(task._ids[i]) < task._state.length[i]:
                can_change[i, [L_, R_]] = False
        args = (task._state, task.n_cavs, action, can_change, task.step_length, task.config.accel, task.config.decel,
                task.network.v_max)
        idm, _ = shield(*args, hdv_cut_in="all", follower_gap="idm")
        brake, _ = shield(*args, hdv_cut_in="all", follower_gap="brake")
        _, _, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(info["executed_action"], idm)
        differed += int((idm != brake).any())
        if terminated or truncated:
            break
    assert differed, "the two rules never answered otherwise: the test saw nothing"


def test_the_envs_shield_can_be_asked_with_another_rule_2c_and_changes_nothing(make_env):
    """A CAV in lane 2 changing right beside an HDV in lane 0 1 m ahead: the env's shield (rule 2c for HDVs ahead)
    refuses it; asked with rule 2c off it keeps it; asking moves nothing, and the step executes the env's own rule."""
    from gitsr.envs import Departure

    env = make_env(n_cavs=1, n_hdvs=1, cav_exits=[2], action_mask=True, cav_safety="shield", shield_hdv_cut_in="ahead")
    env.reset(seed=0, options={"departures": [Departure("cav", 0, lane=2, x=100.0, speed=20.0),
                                              Departure("hdv", 0, lane=0, x=101.0, speed=20.0)]})
    task = env.unwrapped
    change = compose(2, 1)  # change right, keep the speed
    before = (task._state.x.copy(), task._state.lane.copy(), task._mask.copy(), task.sumo.simulation.getTime())
    assert task._shield([change])[0].tolist() == [compose(1, 1)]  # refused: keep the lane
    assert task._shield([change], hdv_cut_in="none")[0].tolist() == [change]
    assert task._shield([change], hdv_cut_in="ahead_left")[0].tolist() == [compose(1, 1)]  # a cut-in to the left
    after = (task._state.x, task._state.lane, task._mask, task.sumo.simulation.getTime())
    for b, a in zip(before, after):
        np.testing.assert_array_equal(b, a)
    road = task.sumo.vehicle.getRoadID("cav0")
    assert task.sumo.vehicle.getLaneIndex("cav0") == 2
    _, _, _, _, info = env.step(np.array([change]))
    assert info["executed_action"].tolist() == [compose(1, 1)]
    # judged by SUMO's lane index after the step, on the same edge: the CAV kept its lane
    assert (task.sumo.vehicle.getRoadID("cav0"), task.sumo.vehicle.getLaneIndex("cav0")) == (road, 2)
