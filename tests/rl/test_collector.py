"""The collector: one loop for one env in this process and N in worker processes, on real SUMO."""

import numpy as np
import pytest

import gitsr
from gitsr.rl.collector import TRAIN_SEED_OFFSET, Collector, LinearEpsilon

KWARGS = {"max_episode_steps": 12}


def keep_policy(obs, epsilon, rng):
    """The same action for every CAV of every env: nothing random, so that runs can be compared."""
    return np.ones(obs["agent_mask"].shape, np.int64)


def record(collector: Collector, episodes: int) -> dict[int, list]:
    """Each env's transitions (reward, terminated, truncated, the observation's features) until ``episodes``
    episodes have ended."""
    seen: dict[int, list] = {}

    def store(i, obs, action, reward, next_obs, terminated, truncated, discount):
        seen.setdefault(i, []).append((float(reward), terminated, truncated, obs["features"].tobytes()))

    for _ in collector.collect(keep_policy, store):
        if len(collector.finished) >= episodes:
            return seen
    raise AssertionError("unreachable: collect never ends by itself")


def test_linear_epsilon_and_its_bounds():
    schedule = LinearEpsilon(1.0, 0.1, 10)
    assert [schedule(s) for s in (0, 5, 10, 50)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    with pytest.raises(ValueError, match="epsilon_end <= epsilon_start"):
        LinearEpsilon(0.1, 0.5)


def test_one_env_and_two_workers_play_the_same_first_episode():
    """Env 0 of two workers starts on the first episode seed, as the one in-process env does: with a policy
    that draws nothing, its episode is the same transition for transition; env 1's is another (the second
    seed). Episodes end by truncation at 12 steps and count 12 env steps each."""
    one = Collector(gitsr.ENV_ID, KWARGS, num_envs=1, seed=3)
    two = Collector(gitsr.ENV_ID, KWARGS, num_envs=2, seed=3)
    try:
        a = record(one, 1)
        b = record(two, 2)
        assert [e["episode_steps"] for e in two.finished] == [12.0, 12.0]
    finally:
        one.close()
        two.close()
    assert len(a[0]) == 12 and a[0] == b[0]
    assert len(b[1]) == 12 and b[1] != b[0]
    assert one.env_steps == 12 and two.env_steps == 24


def test_warm_up_steps_move_nothing_and_episode_seeds_are_training_seeds():
    collector = Collector(gitsr.ENV_ID, KWARGS, exploration=LinearEpsilon(1.0, 0.0, 100), seed=0)
    seeds = []
    try:
        collector.start()
        reset = collector.envs.reset

        def spy(i, seed):
            seeds.append(seed)
            return reset(i, seed)

        collector.envs.reset = spy
        steps = collector.collect(collector.random_policy, lambda *t: None, count=False)
        for _ in range(30):  # two episodes and a half, none of it training
            next(steps)
        assert collector.env_steps == 0 and collector.finished == [] and collector.epsilon == 1.0
        assert len(seeds) == 3 and all(TRAIN_SEED_OFFSET <= s < 2 * TRAIN_SEED_OFFSET for s in seeds)
    finally:
        collector.close()


def test_n_step_transitions_come_through_the_collector():
    got = []
    collector = Collector(gitsr.ENV_ID, KWARGS, n_step=3, gamma=0.5, seed=1)
    try:
        for _ in collector.until_episode_end(keep_policy, lambda *t: got.append(t)):
            pass
    finally:
        collector.close()
    discounts = [t[-1] for t in got]
    # 12 steps, truncated: ten full windows (gamma^3), then the last two, shortened (gamma^2, gamma)
    assert len(got) == 12 and discounts == [0.125] * 10 + [0.25, 0.5]
    with pytest.raises(ValueError, match="n-step returns need the learner's gamma"):
        Collector(gitsr.ENV_ID, n_step=3).start()  # before any env is built


def always_left_accelerating(obs, epsilon, rng):
    """Every CAV changes left and accelerates, every step: the shield replaces it wherever there is no lane
    to the left or no safe gap."""
    return np.zeros(obs["agent_mask"].shape, np.int64)


@pytest.mark.parametrize("store_executed,n_step", [(True, 1), (False, 1), (True, 3)])
def test_a_shielded_step_stores_the_actions_that_ran_or_the_policys(store_executed, n_step):
    """With ``cav_safety="shield"`` the env reports the actions it executed; ``store_executed`` stores those
    (the transitions that happened), otherwise the policy's choice, through an n-step window too (each
    transition with its first step's action). The policy here is always replaced on the leftmost lane, so both
    cases differ from each other in a 12-step episode."""
    got, executed = [], []
    collector = Collector(gitsr.ENV_ID, {**KWARGS, "cav_safety": "shield"}, store_executed=store_executed,
                          n_step=n_step, gamma=0.5, seed=2)
    try:
        collector.start()
        step = collector.envs.step

        def spy(actions):
            results = step(actions)
            executed.append(results[0][4]["executed_action"].copy())
            return results

        collector.envs.step = spy
        for _ in collector.until_episode_end(always_left_accelerating, lambda *t: got.append(t[2].copy())):
            pass
    finally:
        collector.close()
    assert len(got) == len(executed) == 12
    replaced = [not np.array_equal(e, np.zeros_like(e)) for e in executed]
    assert any(replaced)  # the test means something: the shield did replace actions
    for stored, ran in zip(got, executed):
        assert np.array_equal(stored, ran if store_executed else np.zeros_like(ran))
