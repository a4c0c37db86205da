"""The PettingZoo ParallelEnv view of the off-ramp task, on real SUMO."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from pettingzoo.utils.env import ParallelEnv

from gitsr.envs import CavStatus, Departure
from gitsr.envs.actions import KEEP


def test_parallel_api_test_passes(make_parallel_env):
    env = make_parallel_env()
    assert isinstance(env, ParallelEnv)
    parallel_api_test(env, num_cycles=300)


def test_same_seed_same_episode(make_parallel_env):
    """PettingZoo's parallel_seed_test steps two envs at once, which libsumo cannot (one per process):
    the same check, one env after the other."""
    def episode():
        env = make_parallel_env()
        obs, infos = env.reset(seed=42)
        rng = np.random.default_rng(0)
        trace = [(obs, infos)]
        while env.agents:
            actions = {a: np.int64(rng.integers(9)) for a in env.agents}
            trace.append(env.step(actions))
        env.close()
        return trace

    a, b = episode(), episode()
    assert len(a) == len(b) > 1
    for x, y in zip(a, b):
        for dx, dy in zip(x, y):
            assert dx.keys() == dy.keys()
            for agent in dx:
                if isinstance(dx[agent], dict):
                    for k in dx[agent]:
                        np.testing.assert_array_equal(dx[agent][k], dy[agent][k])
                else:
                    assert dx[agent] == dy[agent]


def test_agents_leave_as_their_cavs_exit_and_share_the_team_reward(make_parallel_env):
    env = make_parallel_env(n_hdvs=2)
    # CAV 0 in lane 0 just before ramp 1; CAV 2 far back; CAVs 1 and 3 are not in this scenario
    obs, infos = env.reset(options={"departures": [Departure("cav", 0, lane=0, x=230.0, speed=10.0),
                                                   Departure("cav", 2, lane=1, x=20.0)]})
    assert env.possible_agents == ["cav_0", "cav_1", "cav_2", "cav_3"] and env.agents == ["cav_0", "cav_2"]
    assert obs["cav_2"]["agent_index"] == 2 and obs["cav_2"]["agent_grid"].shape == (3, 51)
    assert obs["cav_0"]["features"].shape == (6, 10)  # shared arrays over every vehicle slot
    for _ in range(10):
        obs, rewards, terms, truncs, infos = env.step({a: 4 for a in env.agents})
        assert len(set(rewards.values())) == 1  # one team reward
        if "cav_0" not in env.agents:
            break
    assert terms["cav_0"] and infos["cav_0"]["status"] == CavStatus.EXITED
    assert env.agents == ["cav_2"] and not terms["cav_2"]
    with pytest.raises(ValueError, match="missing"):
        env.step({})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"cav_2": 4, "cav_9": 4})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"cav_2": 4, "cav2": 4})  # the names before cav_<i>
    with pytest.raises(ValueError, match="integer in 0..8"):
        env.step({"cav_2": 9})


def test_actions_of_agents_that_left_are_accepted_and_ignored(make_parallel_env, monkeypatch):
    """TorchRL sends an action for every agent of its group, live or not: the view takes them and ignores
    them (their values too); the env gets the live agents' actions only."""
    env = make_parallel_env(n_hdvs=2)
    deps = [Departure("cav", 0, lane=0, x=230.0, speed=10.0), Departure("cav", 2, lane=1, x=20.0)]
    env.reset(options={"departures": deps})
    while "cav_0" in env.agents:
        env.step({a: 4 for a in env.agents})
    assert env.agents == ["cav_2"]
    joints, step = [], env.env.step
    monkeypatch.setattr(env.env, "step", lambda action: (joints.append(action.tolist()), step(action))[1])
    # cav_0 has left, cav_1 and cav_3 never were agents: every agent of possible_agents may send one, -1 too
    obs, rewards, terms, truncs, infos = env.step({"cav_0": -1, "cav_1": 3, "cav_2": 0, "cav_3": 8})
    assert joints == [[KEEP, KEEP, 0, KEEP]]
    assert set(obs) == set(rewards) == set(infos) == {"cav_2"}
def test_truncation_ends_every_remaining_agent(make_parallel_env):
    env = make_parallel_env(max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, terms, truncs, infos = env.step({a: 4 for a in env.agents})
    assert env.agents == [] and all(truncs.values())
    metrics = env.env.episode_metrics()  # the episode's, as in the env's last info["metrics"]
    for info in infos.values():
        assert {k: info[f"metrics_{k}"] for k in metrics} == metrics


def test_the_merge_task_has_the_same_view(make_merge_env):
    from gitsr.envs import CavParallelEnv

    env = CavParallelEnv(make_merge_env())
    parallel_api_test(env, num_cycles=200)
    obs, infos = env.reset(seed=3)
    assert obs["cav_0"]["agent_grid"].shape == (4, 51)  # 3 main lanes + the ramp row
    _, _, _, _, infos = env.step({a: 4 for a in env.agents})
    assert "reward_merge" in next(iter(infos.values()))


@pytest.mark.parametrize("key,option,width,full", [
    ("action_mask", "action_mask", 9, lambda task: task.allowed_actions()),
    ("route", "route_observation", 2, lambda task: task.route_observation()),
])
def test_each_agent_gets_its_own_row_of_a_per_cav_key(make_parallel_env, key, option, width, full):
    env = make_parallel_env(**{option: True})
    parallel_api_test(env, num_cycles=100)
    obs, _ = env.reset(seed=5)
    rows = full(env.env)  # the wrapped task env's (n_cavs, width)
    assert obs
    for agent, view in obs.items():
        assert view[key].shape == (width,) and env.observation_space(agent).contains(view)
        np.testing.assert_array_equal(view[key], rows[view["agent_index"]])


def test_every_info_has_the_same_keys_and_types_at_reset_and_at_every_step(make_parallel_env):
    """Libraries build their specs from the reset's infos (TorchRL): no key may come or go later, no
    type change; the metrics are there every step, the episode's own in the last one."""
    env = make_parallel_env(n_hdvs=2, max_episode_steps=30)
    obs, infos = env.reset(seed=1)
    keys = {"status": int, "reward_speed": float, "reward_collision": float, "reward_intention": float,
            "metrics_success_rate": float, "metrics_collisions": float, "metrics_mean_speed": float,
            "metrics_return": float}
    rng = np.random.default_rng(1)
    steps = 0
    while True:
        assert infos and obs.keys() == infos.keys()
        for agent, info in infos.items():
            assert {k: type(v) for k, v in info.items()} == keys, agent
            assert env.observation_space(agent).contains(obs[agent])  # adjacency a Box(0, 1, int8) now
        if steps == 0:
            assert all(info["reward_speed"] == 0.0 and info["metrics_return"] == 0.0 for info in infos.values())
        if not env.agents:
            break
        obs, rewards, _, _, infos = env.step({a: int(rng.integers(9)) for a in env.agents})
        steps += 1
        returns = {info["metrics_return"] for info in infos.values()}
        assert len(returns) == 1  # one episode: every agent has its metrics
    final = env.env.episode_metrics()
    assert infos and all({k: info[f"metrics_{k}"] for k in final} == final for info in infos.values())
    assert steps <= 30
