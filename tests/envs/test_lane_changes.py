"""Every lateral action from every lane on every edge of both tasks, judged by SUMO's own lane index.

An observation row is not a SUMO lane index (the merge task's row 0 is the ramp side), so the ground
truth here is ``vehicle.getLaneIndex`` and ``edge.getLaneNumber`` read from SUMO before and after the
step, never the env's arrays; the action mask's lane rule is judged against the same ground truth.
"""

import numpy as np
import pytest

from gitsr.envs import CavStatus, Departure
from gitsr.envs.actions import KEEP, LANE_CHANGE, LAT_KEEP, LAT_LEFT, LAT_RIGHT, LON_MAINTAIN, compose

LATS = (LAT_LEFT, LAT_KEEP, LAT_RIGHT)


def _cases(env):
    """(edge, row, x) of a point in the middle of every lane of every main-road edge, rows as Departure lanes."""
    if hasattr(env.network, "accel_end"):  # the merge task: rows 1 + i on main0 / main2, 0 + i on main1
        road = env.network
        return [("main0", row, 60.0) for row in range(1, road.n_lanes + 1)] + \
               [("main1", row, 200.0) for row in range(0, road.n_lanes + 1)] + \
               [("main2", row, 320.0) for row in range(1, road.n_lanes + 1)]
    net = env.network
    starts = [net.edge_start[e] for e in net.main_edges]
    ends = list(net.exits) + [net.length]
    return [(edge, lane, (start + end) / 2 + 2.5) for edge, start, end in zip(net.main_edges, starts, ends)
            for lane in range(net.n_lanes)]


def _one_step(env, row, x, lat, others=()):
    obs, _ = env.reset(options={"departures": [Departure("cav", 0, lane=row, x=x, speed=5.0), *others]})
    assert env._status[0] == CavStatus.DRIVING
    edge, before = env.sumo.vehicle.getRoadID("cav0"), env.sumo.vehicle.getLaneIndex("cav0")
    n_lanes = env.sumo.edge.getLaneNumber(edge)
    actions = np.full(env.n_cavs, KEEP)
    actions[0] = compose(lat, LON_MAINTAIN)
    obs_after, _, _, _, info = env.step(actions)
    assert info["cav_status"][0] == CavStatus.DRIVING and info["collisions"] == 0
    assert env.sumo.vehicle.getRoadID("cav0") == edge  # still on the edge: the change is judged there
    return obs, edge, before, n_lanes, env.sumo.vehicle.getLaneIndex("cav0")


@pytest.mark.parametrize("task", ["offramp", "merge"])
def test_every_lateral_action_from_every_lane_on_every_edge(task, make_env, make_merge_env):
    env = (make_env if task == "offramp" else make_merge_env)(n_hdvs=0, action_mask=True)
    seen = set()
    for edge_name, row, x in _cases(env):
        for lat in LATS:
            obs, edge, before, n_lanes, after = _one_step(env, row, x, lat)
            assert edge == edge_name
            wanted = before + LANE_CHANGE[lat]
            expected = wanted if 0 <= wanted < n_lanes else before  # a change off the edge's lanes is no change
            assert after == expected, (task, edge, before, lat)
            # the mask allows a change exactly where SUMO has the lane (no other vehicle is near)
            allowed = bool(obs["action_mask"][0, compose(lat, LON_MAINTAIN)])
            assert allowed == (0 <= wanted < n_lanes), (task, edge, before, lat)
            seen.add((edge, before))
    # every lane of every edge was a starting lane (the merge task's main1 has the acceleration lane too)
    lanes = sum(env.sumo.edge.getLaneNumber(e) for e in {e for e, _ in seen})
    assert len(seen) == lanes


def test_merge_mask_judges_the_lane_a_change_reaches(make_merge_env):
    # CAV 0 on main lane 0 (row 1) at x = 60: a "left" reaches main lane 1 (row 2), so an HDV beside in
    # main lane 2 does not forbid it, and one beside in main lane 1 does
    env = make_merge_env(n_hdvs=1, n_ramp_hdvs=0, action_mask=True)
    left = compose(LAT_LEFT, LON_MAINTAIN)
    for hdv_row, allowed in ((3, True), (2, False)):
        hdv = Departure("hdv", 0, lane=hdv_row, x=60.0, speed=5.0)
        obs, edge, before, n_lanes, after = _one_step(env, 1, 60.0, LAT_LEFT if allowed else LAT_KEEP, [hdv])
        assert env.sumo.vehicle.getLaneIndex("hdv0") == hdv_row - 1  # SUMO's own lane of the HDV
        assert bool(obs["action_mask"][0, left]) == allowed
        if allowed:  # taken: no collision (checked in _one_step), and it is now in main lane 1
            assert (edge, before, after) == ("main0", 0, 1)
    assert not obs["action_mask"][0, compose(LAT_RIGHT, LON_MAINTAIN)]  # no lane right of main lane 0 here
