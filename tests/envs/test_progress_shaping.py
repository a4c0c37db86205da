"""Potential-based progress shaping (TaskConfig.w_progress): the potential on hand-built scenes of both tasks, and in
a real episode the shaped reward is route_gamma * Phi(s') - Phi(s) per CAV, summing to the potentials' ends."""

import numpy as np
import pytest

import gitsr
from gitsr.envs import make
from gitsr.envs.observation import VehicleState
from gitsr.envs.tracker import DRIVING
from gitsr.rl.data import check_learner_on_env


def scene(env, rows):
    """rows: (slot, x, lane) of the CAVs on the road; the others are not."""
    s = VehicleState.empty(env.n_vehicles)
    for k, x, lane in rows:
        s.present[k], s.x[k], s.lane[k] = True, x, lane
    env._state = s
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
    length = env.network.length
    phi = scene(env, [(0, env.network.accel_end - 25.0, 0), (2, length - 120.0, 2), (3, length - 5.0, 1)])
    assert phi.tolist() == [pytest.approx(-(length - env.network.accel_end + 25.0) / 100), 0.0,
                            pytest.approx(-1.2), pytest.approx(-0.05)]


@pytest.mark.parametrize("env_id", [gitsr.ENV_ID, gitsr.MERGE_ENV_ID])
def test_the_progress_reward_of_an_episode_is_the_potential_difference(env_id, tmp_path):
    # the same episode without the term beside it (a second env in the process: SUMO over TraCI) gives each CAV's
    # reward less its own shaping
    env = make(env_id, w_progress=3.0, route_gamma=0.9, network_cache=tmp_path)
    bare = make(env_id, route_gamma=0.9, network_cache=tmp_path)
    try:
        env.reset(seed=3)
        bare.reset(seed=3)
        env.action_space.seed(0)
        before = env.unwrapped._progress.copy()
        first, discounted, g, paid = before.copy(), 0.0, 1.0, 0.0
        assert (first < 0).any()  # a CAV on the road has its distance to go
        while True:
            action = env.action_space.sample()
            _, reward, terminated, truncated, info = env.step(action)
            _, bare_reward, *_, bare_info = bare.step(action)
            phi = info["progress_potential"]
            shaped = 0.9 * phi - before
            assert info["reward_progress"] == pytest.approx(shaped.sum())
            assert reward == pytest.approx(bare_reward + 3.0 * shaped.sum())
            assert info["cav_reward"] == pytest.approx(bare_info["cav_reward"] + 3.0 * shaped)
            assert (phi[info["cav_status"] != DRIVING] == 0).all()  # only CAVs on the road have a potential
            paid += float(np.abs(shaped).sum())
            discounted += g * shaped.sum()
            g *= 0.9
            before = phi
            if terminated or truncated:
                break
        assert paid > 0
        assert discounted == pytest.approx(g * before.sum() - first.sum())  # it telescopes
    finally:
        env.close()
        bare.close()


def test_without_a_weight_the_progress_term_is_reported_and_not_summed(make_env):
    env = make_env()
    env.reset(seed=0)
    _, reward, *_, info = env.step(np.full(env.n_cavs, 4))
    assert "reward_progress" in info and "progress" not in env.reward.weights
    assert info["reward_progress"] != 0.0  # the CAVs drove on: the term was computed
    assert reward == pytest.approx(sum(w * info[f"reward_{t}"] for t, w in env.reward.weights.items()))


def test_progress_shaping_needs_the_learners_discount():
    from gitsr.rl import MADQN

    env = make(gitsr.ENV_ID, w_progress=5.0, route_gamma=0.99)
    module = MADQN.__new__(MADQN)
    module.gamma = 0.98  # only the discount is read before the network
    with pytest.raises(ValueError, match=r"route_gamma \(0.99\) must be the learner's gamma \(0.98\) .*w_progress"):
        check_learner_on_env(module, env, gitsr.ENV_ID, per_cav_reward=True)
    with pytest.raises(ValueError, match="w_progress"):
        make(gitsr.ENV_ID, w_progress=float("nan"))
