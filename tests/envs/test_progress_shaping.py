"""Potential-based progress shaping (TaskConfig.w_progress): the potential on hand-built scenes of both tasks, and in
a real episode each CAV's shaped reward is route_gamma * Phi(s') - Phi(s) against SUMO's own positions, from the
step after it entered the road."""

import numpy as np
import pytest

import gitsr
from gitsr.envs import make
from gitsr.testing import place_cavs
from gitsr.envs.tracker import DRIVING
from gitsr.rl.data import check_learner_on_env


def scene(env, rows):
    """rows: (slot, x, lane) of the CAVs on the road; the others are not."""
    place_cavs(env, rows)
    return env.progress_potential()


def test_the_off_ramp_potential_is_the_distance_to_the_cavs_own_diverge(make_env):
    env = make_env(cav_exits=[1, 1, 2, 1])  # exits at 250 and 370 m
    # CAV 0: 100 m before exit 1; CAV 1: 30 m before it, in any lane; CAV 2: 270 m before exit 2; CAV 3 absent
    assert scene(env, [(0, 150.0, 2), (1, 220.0, 0), (2, 100.0, 1)]).tolist() == [
        pytest.approx(-1.0), pytest.approx(-0.3), pytest.approx(-2.7), 0.0]
    # past its own diverge (it missed it, and drives on to fail): nothing left to gain by driving
    assert scene(env, [(0, 260.0, 1)]).tolist() == [0.0, 0.0, 0.0, 0.0]
    assert scene(env, []).tolist() == [0.0] * 4


def test_the_merge_potential_is_the_distance_to_the_roads_end_for_every_cav(make_merge_env):
    env = make_merge_env(n_cavs=4)  # CAVs 0, 1 start on the ramp
    length, merge_x = env.network.length, env.config.merge_x
    # CAV 0 in the acceleration lane, CAV 1 on the ramp itself (row 0 before merge_x), CAVs 2, 3 on the main road
    phi = scene(env, [(0, env.network.accel_end - 25.0, 0), (1, merge_x - 40.0, 0), (2, length - 120.0, 2),
                      (3, length - 5.0, 1)])
    assert phi.tolist() == [pytest.approx(-(length - env.network.accel_end + 25.0) / 100),
                            pytest.approx(-(length - merge_x + 40.0) / 100), pytest.approx(-1.2), pytest.approx(-0.05)]


def sumo_potential(env):
    """Each CAV's Phi from SUMO itself: its front bumper's x (vehicle.getPosition) against the x of its goal
    (the off-ramp task: its own exit; the merge task: the road's end), 0 for a CAV not in SUMO's list."""
    task = env.unwrapped
    goal = ([float(task.network.exits[e - 1]) for e in task.cav_exits] if hasattr(task, "cav_exits")
            else [task.config.road_length] * task.n_cavs)
    ids = set(task.sumo.vehicle.getIDList())
    return np.array([-max(goal[i] - task.sumo.vehicle.getPosition(f"cav{i}")[0], 0.0) / 100 if f"cav{i}" in ids
                     else 0.0 for i in range(task.n_cavs)])


@pytest.mark.parametrize("env_id", [gitsr.ENV_ID, gitsr.MERGE_ENV_ID])
def test_the_progress_reward_is_the_potential_difference_from_where_each_cav_entered(env_id, tmp_path):
    # the same episode without the term beside it (a second env in the process: SUMO over TraCI) gives each CAV's
    # reward less its own shaping
    env = make(env_id, w_progress=3.0, route_gamma=0.9, network_cache=tmp_path)
    bare = make(env_id, route_gamma=0.9, network_cache=tmp_path)
    try:
        env.reset(seed=3)
        bare.reset(seed=3)
        env.action_space.seed(0)
        before = sumo_potential(env)
        assert before == pytest.approx(env.unwrapped._progress)
        entered = left = 0
        while True:
            action = env.action_space.sample()
            _, reward, terminated, truncated, info = env.step(action)
            _, bare_reward, *_, bare_info = bare.step(action)
            phi = sumo_potential(env)
            on_road_before, on_road = before != 0, info["cav_status"] == DRIVING
            assert info["progress_potential"] == pytest.approx(phi)
            assert (phi[~on_road] == 0).all()  # only CAVs on the road have a potential
            expected = np.where(on_road_before, 0.9 * phi - before, 0.0)  # nothing in the step a CAV enters
            assert info["cav_reward"] - bare_info["cav_reward"] == pytest.approx(3.0 * expected)
            assert info["reward_progress"] == pytest.approx(expected.sum())
            assert reward == pytest.approx(bare_reward + 3.0 * expected.sum())
            entered += int((on_road & ~on_road_before).sum())
            left += int((on_road_before & ~on_road).sum())
            before = phi
            if terminated or truncated:
                break
        # CAVs entered after the start (their entry paid nothing) and left (paid what they had left)
        assert entered > 0 and left > 0, (entered, left)
    finally:
        env.close()
        bare.close()


def test_progress_shaping_needs_the_learners_discount(tmp_path):
    from gitsr.rl import MADQN

    module = MADQN.__new__(MADQN)
    module.gamma = 0.98  # only the discount is read before the network
    env = make(gitsr.ENV_ID, w_progress=5.0, route_gamma=0.99, network_cache=tmp_path)
    try:
        with pytest.raises(ValueError, match=r"route_gamma \(0.99\) must be the learner's gamma \(0.98\) .*w_progress"):
            check_learner_on_env(module, env, gitsr.ENV_ID, per_cav_reward=True)
    finally:
        env.close()
    with pytest.raises(ValueError, match="w_progress"):
        make(gitsr.ENV_ID, w_progress=float("nan"))
