"""Reward terms and their reductions on hand-built scenes (no simulator needed): each CAV's terms are the
only source, the team's terms and reward follow by the declared reductions."""

import numpy as np
import pytest

from gitsr.envs import rewards
from gitsr.envs.observation import VehicleState
from gitsr.envs.rewards import Reward, Term
from gitsr.envs.tracker import EXITED, CavTracker


def scene(rows, n_slots=5):
    """rows: (slot, x, v, lane) of the present vehicles."""
    s = VehicleState.empty(n_slots)
    for k, x, v, lane in rows:
        s.present[k], s.x[k], s.v[k], s.lane[k] = True, x, v, lane
    return s


def test_intention_per_cav():
    exits = [250.0, 370.0]
    # CAV 0 in lane 0 30 m before its exit, CAV 1 in lane 1: none
    s = scene([(0, 220.0, 20.0, 0), (1, 360.0, 10.0, 1)])
    assert rewards.intention(s, 2, exits, 50.0) == [pytest.approx(1 - 30 / 50), 0.0]
    # both in lane 0: the exit-2 CAV 10 m before 370; a CAV 60 m before its exit earns nothing
    s = scene([(0, 190.0, 20.0, 0), (1, 360.0, 10.0, 0)])
    assert rewards.intention(s, 2, exits, 50.0) == [0.0, pytest.approx(1 - 10 / 50)]
    # an exit-1 CAV past 250 earns none, even in lane 0 before exit 2; an absent CAV none
    s = scene([(0, 340.0, 20.0, 0)])
    assert rewards.intention(s, 2, exits, 50.0) == [0.0, 0.0]


def test_speed_is_zero_for_an_absent_cav():
    s = scene([(1, 100.0, 12.5, 2), (3, 50.0, 20.0, 0)])  # slot 3 is an HDV
    assert rewards.speed(s, 2) == [0.0, 12.5]


def test_reductions_and_weights():
    reward = Reward([Term("speed", "mean_of_present", 25.0), Term("collision", "per_collision"), Term("intention"),
                     Term("success")], {"speed": 3.0, "collision": 9.0, "intention": 15.0})
    raw = {"speed": [20.0, 10.0, 0.0], "collision": [0.0, -1.0, -1.0], "intention": [0.4, 0.0, 0.0],
           "success": [1.0, 0.0, 0.0]}
    # CAVs 1 and 2 collided with each other: one collision for the team, one for each of them
    team, total, own = reward(raw, present=[True, True, False], n_collisions=1)
    assert team == {"speed": (20.0 + 10.0) / 2 / 25.0, "collision": -1.0, "intention": 0.4, "success": 1.0}
    assert total == pytest.approx(3 * 0.6 - 9 + 15 * 0.4)
    np.testing.assert_allclose(own, [3 * 0.8 + 15 * 0.4, 3 * 0.4 - 9, -9.0])
    assert "success" not in reward.weights  # reported, not summed


def test_no_cav_on_the_road_is_speed_zero():
    reward = Reward([Term("speed", "mean_of_present", 25.0)], {"speed": 1.0})
    team, total, own = reward({"speed": [0.0, 0.0]}, [False, False], 0)
    assert team == {"speed": 0.0} and total == 0.0 and own.tolist() == [0.0, 0.0]


def test_a_bad_declaration_is_refused():
    with pytest.raises(ValueError, match="reduction must be one of"):
        Term("speed", "median")
    with pytest.raises(ValueError, match=r"weights for unknown terms \['merge'\]"):
        Reward([Term("speed")], {"speed": 1.0, "merge": 2.0})


def test_collision_and_flag_terms_come_from_the_tracker():
    tracker = CavTracker(3)
    tracker.start([0, 1, 2], [])
    tracker.collide([1, 2])
    tracker.finish(0, EXITED)
    assert rewards.collision(tracker) == [-0.0, -1.0, -1.0]
    assert rewards.flags(3, tracker.exited) == [1.0, 0.0, 0.0]
    tracker.begin()  # a new step: nothing new
    assert rewards.collision(tracker) == [-0.0, -0.0, -0.0] and rewards.flags(3, tracker.exited) == [0.0] * 3
