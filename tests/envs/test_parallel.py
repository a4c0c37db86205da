"""The PettingZoo ParallelEnv view of the off-ramp task, on real SUMO."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from pettingzoo.utils.env import ParallelEnv

from gitsr.envs import CavStatus, Departure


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
    assert env.possible_agents == ["cav0", "cav1", "cav2", "cav3"] and env.agents == ["cav0", "cav2"]
    assert obs["cav2"]["agent_index"] == 2 and obs["cav2"]["agent_grid"].shape == (3, 51)
    assert obs["cav0"]["features"].shape == (6, 10)  # shared arrays over every vehicle slot
    for _ in range(10):
        obs, rewards, terms, truncs, infos = env.step({a: 4 for a in env.agents})
        assert len(set(rewards.values())) == 1  # one team reward
        if "cav0" not in env.agents:
            break
    assert terms["cav0"] and infos["cav0"]["status"] == CavStatus.EXITED
    assert env.agents == ["cav2"] and not terms["cav2"]
    with pytest.raises(ValueError, match="missing"):
        env.step({})
    with pytest.raises(ValueError, match="not agents now"):
        env.step({"cav2": 4, "cav0": 4})
    with pytest.raises(ValueError, match="integer in 0..8"):
        env.step({"cav2": 9})


def test_truncation_ends_every_remaining_agent(make_parallel_env):
    env = make_parallel_env(max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, terms, truncs, infos = env.step({a: 4 for a in env.agents})
    assert env.agents == [] and all(truncs.values()) and "metrics" in next(iter(infos.values()))


def test_the_merge_task_has_the_same_view(make_merge_env):
    from gitsr.envs import CavParallelEnv

    env = CavParallelEnv(make_merge_env())
    parallel_api_test(env, num_cycles=200)
    obs, infos = env.reset(seed=3)
    assert obs["cav0"]["agent_grid"].shape == (4, 51)  # 3 main lanes + the ramp row
    _, _, _, _, infos = env.step({a: 4 for a in env.agents})
    assert "reward_merge" in next(iter(infos.values()))


def test_each_agent_gets_its_own_action_mask(make_parallel_env):
    env = make_parallel_env(action_mask=True)
    parallel_api_test(env, num_cycles=100)
    obs, _ = env.reset(seed=5)
    full = env.env.allowed_actions()  # the wrapped task env's (n_cavs, 9)
    assert obs
    for agent, view in obs.items():
        assert view["action_mask"].shape == (9,) and env.observation_space(agent).contains(view)
        np.testing.assert_array_equal(view["action_mask"], full[view["agent_index"]])
