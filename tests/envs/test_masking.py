"""The action mask: its rule on hand-built scenes, and the env's ``action_mask`` key on SUMO."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gitsr
from gitsr.envs import Departure
from gitsr.envs.actions import compose
from gitsr.envs.masking import FOLLOWER_DECEL, FOLLOWER_REACTION, MIN_GAP, action_mask
from gitsr.testing import scene

L_, K_, R_ = 0, 1, 2  # lat: left, keep, right
ACC, KEEPV, DEC = 0, 1, 2  # lon
DT, ACCEL, DECEL, VMAX = 0.5, 3.0, 3.0, 25.0


def mask_of(state, n_cavs=1, can_change=None):
    if can_change is None:
        can_change = np.ones((n_cavs, 3), bool)
    return action_mask(state, n_cavs, can_change, DT, ACCEL, DECEL, VMAX).reshape(n_cavs, 3, 3)


def test_an_empty_road_allows_everything_the_lanes_allow():
    m = mask_of(scene((100.0, 20.0, 1)), can_change=np.array([[True, True, False]]))
    assert m[0].tolist() == [[1, 1, 1], [1, 1, 1], [0, 0, 0]]  # no lane to the right


def test_a_vehicle_beside_blocks_the_change_into_its_lane():
    # CAV at x=100 in lane 1; an HDV in lane 0 overlapping it (front at 103, back at 98)
    m = mask_of(scene((100.0, 20.0, 1), (103.0, 20.0, 0)))
    assert m[0, R_].tolist() == [0, 0, 0]
    assert m[0, L_].tolist() == [1, 1, 1] and m[0, K_].tolist() == [1, 1, 1]


def test_leader_rule_hand_computed():
    # leader in the own lane at 10 m/s, CAV at 20 m/s. After the step the leader's back is at
    # x_l - 5 + 10 * 0.5; the CAV's front at 100 + (20 + v') / 2 * 0.5. Required gap:
    # MIN_GAP + v' * 0.5 + (v'^2 - 10^2) / (2 * 3).
    def required(v_new):
        return MIN_GAP + v_new * DT + max(v_new ** 2 - 100.0, 0.0) / (2 * DECEL)

    def gap(x_l, v_new):
        return (x_l - 5.0 + 10.0 * DT) - (100.0 + (20.0 + v_new) / 2 * DT)

    v_acc, v_keep, v_dec = 21.5, 20.0, 18.5
    # a leader position where maintaining is just allowed but accelerating is not
    x_l = 100.0 + 5.0 - 10.0 * DT + (20.0 + v_keep) / 2 * DT + required(v_keep) + 0.01
    assert gap(x_l, v_keep) >= required(v_keep) and gap(x_l, v_acc) < required(v_acc)
    m = mask_of(scene((100.0, 20.0, 1), (x_l, 10.0, 1)))
    assert m[0, K_].tolist() == [0, 1, 1]
    assert gap(x_l, v_dec) >= required(v_dec)
    # 0.02 m closer: maintaining is not allowed either; decelerating (always allowed) stays
    m = mask_of(scene((100.0, 20.0, 1), (x_l - 0.02, 10.0, 1)))
    assert m[0, K_].tolist() == [0, 0, 1]


def test_follower_rule_hand_computed():
    # a follower in lane 2 at 25 m/s behind a CAV at 15 m/s in lane 1; after the step the CAV's back
    # is at 100 - 5 + (15 + v') / 2 * 0.5, the follower's front at x_f + 25 * 0.5
    def required(v_new):
        return MIN_GAP + 25.0 * FOLLOWER_REACTION + (25.0 ** 2 - v_new ** 2) / (2 * FOLLOWER_DECEL)

    v_acc = 16.5
    x_f = 100.0 - 5.0 + (15.0 + v_acc) / 2 * DT - 25.0 * DT - required(v_acc) - 0.01  # accelerating just fits
    m = mask_of(scene((100.0, 15.0, 1), (x_f, 25.0, 2)))
    assert m[0, L_].tolist() == [1, 0, 0]  # maintaining or braking in front of it is not safe
    assert m[0, K_].tolist() == [1, 1, 1]  # the own lane's follower is not the CAV's to keep away
    m = mask_of(scene((100.0, 15.0, 1), (x_f + 0.02, 25.0, 2)))
    assert m[0, L_].tolist() == [0, 0, 0]


def test_keep_lane_and_decelerate_is_always_allowed_and_absent_cavs_allow_all():
    # boxed in: vehicles overlapping on both sides and one just ahead
    s = scene((100.0, 20.0, 1), (101.0, 20.0, 0), (101.0, 20.0, 2), (104.0, 0.0, 1), (50.0, 10.0, 0))
    s.present[4] = False  # an absent vehicle blocks nothing
    m = mask_of(s, n_cavs=2)  # slot 1 is a second CAV, boxed in too
    assert m[0].reshape(-1).tolist() == [0, 0, 0, 0, 0, 1, 0, 0, 0]
    s.present[1] = False
    assert mask_of(s, n_cavs=2)[1].reshape(-1).tolist() == [1] * 9


def test_the_env_adds_the_mask_and_keeps_everything_else(make_env):
    plain = make_env()
    obs, _ = plain.reset(seed=3)
    trace = [obs]
    for _ in range(5):
        trace.append(plain.step([4] * 4)[0])
    plain.close()
    assert "action_mask" not in plain.observation_space.spaces and "action_mask" not in obs
    masked = make_env(action_mask=True)
    obs, _ = masked.reset(seed=3)
    got = [obs]
    for _ in range(5):
        got.append(masked.step([4] * 4)[0])
    for a, b in zip(trace, got):
        assert set(b) == set(a) | {"action_mask"}
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
        assert masked.observation_space.contains(b)
        assert b["action_mask"].shape == (4, 9) and b["action_mask"][:, compose(K_, DEC)].all()


def test_the_env_masks_a_change_into_a_vehicle_beside(make_env):
    env = make_env(n_cavs=1, n_hdvs=1, cav_exits=(1,), action_mask=True)
    obs, _ = env.reset(seed=0, options={"departures": [Departure("cav", 0, lane=1, x=100.0, speed=10.0),
                                                       Departure("hdv", 0, lane=0, x=102.0, speed=10.0)]})
    m = obs["action_mask"].reshape(3, 3)
    assert m[R_].tolist() == [0, 0, 0]  # the HDV is beside it in lane 0
    assert m[L_].tolist() == [1, 1, 1] and m[K_].tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="action_mask"):
        make_env(action_mask="yes")


def test_check_env_with_the_mask():
    env = gym.make(gitsr.ENV_ID, action_mask=True)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_the_idm_follower_rule_hand_computed():
    # a follower in lane 2 at 15 m/s behind a CAV at 20 m/s in lane 1. IDM's secure gap behind its minGap of 2.5 m:
    # 15 * 1 + 15 * (15 - v') / (2 * sqrt(2.6 * 4.5)): 6.5 m at v' = 20, where the braking rule asks 2 + 15 = 17 m
    def required(v_new):
        return 2.5 + max(15.0 + 15.0 * (15.0 - v_new) / (2 * np.sqrt(2.6 * 4.5)), 0.0)

    def x_f_at(v_new, gap):  # the follower's x where the gap after the step is ``gap``
        return 100.0 - 5.0 + (20.0 + v_new) / 2 * DT - 15.0 * DT - gap

    v_keep = 20.0
    assert required(v_keep) < MIN_GAP + 15.0 * FOLLOWER_REACTION  # idm asks less behind a faster CAV
    x_f = x_f_at(v_keep, required(v_keep) + 0.01)  # maintaining just fits; braking does not
    s = scene((100.0, 20.0, 1), (x_f, 15.0, 2))
    idm = action_mask(s, 1, np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX, "idm").reshape(3, 3)
    assert idm[L_].tolist() == [1, 1, 0]
    assert mask_of(s)[0, L_].tolist() == [0, 0, 0]  # the braking rule refuses every change into that gap
    s = scene((100.0, 20.0, 1), (x_f + 0.02, 15.0, 2))  # 0.02 m closer: maintaining does not fit either
    idm = action_mask(s, 1, np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX, "idm").reshape(3, 3)
    assert idm[L_].tolist() == [1, 0, 0]
    with pytest.raises(ValueError, match="follower_gap must be one of \\['brake', 'idm'\\], got 'krauss'"):
        action_mask(s, 1, np.ones((1, 3), bool), DT, ACCEL, DECEL, VMAX, "krauss")


def test_the_idm_need_is_smaller_behind_a_faster_cav_and_larger_behind_a_much_slower_one():
    from gitsr.envs.masking import follower_need as need

    assert need(15.0, 20.0, "idm") == pytest.approx(2.5 + 15.0 - 15.0 * 5.0 / (2 * (2.6 * 4.5) ** 0.5))
    assert need(15.0, 20.0, "brake") == pytest.approx(2.0 + 15.0)
    assert need(25.0, 5.0, "idm") > need(25.0, 5.0, "brake")  # 2.5 + 25 + 73.1 against 2 + 25 + 66.7
    with pytest.raises(ValueError, match="follower_gap must be one of \\['brake', 'idm'\\], got 'krauss'"):
        need(15.0, 20.0, "krauss")


def test_follower_gap_needs_the_mask_or_the_shield_and_reaches_both(make_env):
    with pytest.raises(ValueError, match="follower_gap='idm' is a rule of the action mask and the shield: it needs"):
        gym.make(gitsr.ENV_ID, follower_gap="idm")
    with pytest.raises(ValueError, match="follower_gap must be one of \\['brake', 'idm'\\], got 'IDM'"):
        gym.make(gitsr.ENV_ID, action_mask=True, follower_gap="IDM")
    from gitsr.envs.config import reference_env_kwargs

    # a reference policy reads no mask: without the shield the rule goes with it; with the shield it stays
    assert reference_env_kwargs({"action_mask": True, "follower_gap": "idm"}) == {}
    assert reference_env_kwargs({"cav_safety": "shield", "follower_gap": "idm"}) == {"cav_safety": "shield",
                                                                                      "follower_gap": "idm"}
    env = make_env(action_mask=True, cav_safety="shield", follower_gap="idm")
    env.reset(seed=0)
    task = env.unwrapped
    differed = 0
    for _ in range(30):
        obs, *_ = env.step(np.full(task.n_cavs, compose(K_, KEEPV)))
        args = (task._state, task.n_cavs, task._can_change(), task.step_length, task.config.accel,
                task.config.decel, task.network.v_max)
        np.testing.assert_array_equal(obs["action_mask"], action_mask(*args, "idm"))
        differed += int((action_mask(*args, "brake") != obs["action_mask"]).any())
    assert differed, "in 30 steps of traffic the two rules never differed: the test saw nothing"


@pytest.mark.parametrize("follower_gap", ["brake", "idm"])
@pytest.mark.parametrize("seed", range(40))
def test_the_kernel_matches_the_numpy_statement_of_the_rule(seed, follower_gap):
    """Dense random scenes, positions and speeds on coarse grids so that gaps meet the bounds exactly too."""
    from gitsr.envs.observation import VehicleState
    from tests.envs.reference import reference_action_mask

    rng = np.random.default_rng(seed)
    n_cavs, n = 4, 12
    s = VehicleState.empty(n)
    s.present[:] = rng.random(n) < 0.85
    s.x[:] = rng.integers(0, 120, n) * 0.5
    s.v[:] = rng.integers(0, 51, n) * 0.5
    s.lane[:] = rng.integers(0, 3, n)
    s.length[:] = 5.0
    can_change = rng.random((n_cavs, 3)) < 0.8
    can_change[:, 1] = True
    args = (s, n_cavs, can_change, 0.5, 3.0, 3.0, 25.0, follower_gap)
    np.testing.assert_array_equal(action_mask(*args), reference_action_mask(*args))
