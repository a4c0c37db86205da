"""Envs in worker processes, on real SUMO: the same episodes as in-process, restarts, errors."""

import logging
import os
import signal

import numpy as np
import pytest

import gitsr
from gitsr.rl.workers import EnvWorkers, EnvWorkerError


@pytest.fixture
def workers(tmp_path_factory):
    w = EnvWorkers(gitsr.ENV_ID, {"network_cache": str(tmp_path_factory.getbasetemp() / "networks")}, n=2)
    yield w
    w.close()


def test_workers_play_the_same_episodes_as_an_env_in_this_process(workers, make_env):
    env = make_env()
    local, _ = env.reset(seed=11)
    remote = [workers.reset(i, seed)[0] for i, seed in enumerate((11, 12))]
    for k in local:
        np.testing.assert_array_equal(remote[0][k], local[k])
    assert any((remote[0][k] != remote[1][k]).any() for k in local)  # another seed, another scene
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.integers(0, 9, (2, 4))
        results = workers.step(actions)
        want = env.step(actions[0])
        for k in want[0]:
            np.testing.assert_array_equal(results[0][0][k], want[0][k])
        assert results[0][1:4] == want[1:4]


def test_a_killed_worker_is_restarted_with_a_warning(workers, caplog):
    for i in range(2):
        workers.reset(i, i)
    os.kill(workers.pids[1], signal.SIGKILL)
    with caplog.at_level(logging.WARNING, logger="gitsr.rl.workers"):
        results = workers.step(np.full((2, 4), 4))
    assert results[0] is not None and results[1] is None
    assert "env worker 1" in caplog.text and "restarting it" in caplog.text and workers.restarts == 1
    obs, _ = workers.reset(1, 5)  # the new worker plays on
    assert obs["agent_mask"].shape == (4,)
    assert workers.step(np.full((2, 4), 4))[1] is not None


def test_an_env_error_inside_a_worker_is_raised_with_its_traceback(workers):
    workers.reset(0, 0)
    workers.reset(1, 0)
    with pytest.raises(EnvWorkerError, match="(?s)worker 0.*raised.*action must have shape"):
        workers.step(np.zeros((2, 3), np.int64))


def test_a_bad_env_argument_fails_at_start():
    with pytest.raises(EnvWorkerError, match="n_cavs must be an integer >= 1"):
        EnvWorkers(gitsr.ENV_ID, {"n_cavs": 0}, n=1)
