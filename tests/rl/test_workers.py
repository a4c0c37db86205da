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


class _KilledWhileStarting(EnvWorkers):
    """Workers whose first ``kills`` processes are killed right after they are started, before they report ready."""

    kills = 1

    def _start(self, i):
        self.started = getattr(self, "started", 0) + 1
        super()._start(i)
        if self.kills:
            self.kills -= 1
            self._procs[i].kill()


def test_a_worker_killed_while_starting_is_restarted_like_a_later_death(tmp_path_factory, caplog):
    cache = {"network_cache": str(tmp_path_factory.getbasetemp() / "networks")}
    with caplog.at_level(logging.WARNING, logger="gitsr.rl.workers"):
        w = _KilledWhileStarting(gitsr.ENV_ID, cache, n=2)
    try:
        assert w.restarts == 1 and w.started == 3
        assert "env worker 0" in caplog.text and "died while starting" in caplog.text and "restarting it" in caplog.text
        obs, _ = w.reset(0, 5)  # the restarted worker plays
        assert obs["agent_mask"].shape == (4,)
    finally:
        w.close()


def test_a_worker_that_never_starts_is_one_error_after_its_restarts(monkeypatch):
    monkeypatch.setattr(_KilledWhileStarting, "kills", 10**6)
    with pytest.raises(EnvWorkerError) as err:
        _KilledWhileStarting(gitsr.ENV_ID, {}, n=1, max_restarts=2)
    message = str(err.value)
    assert "\n" not in message
    assert "env worker 0" in message and "died while starting" in message and "2 restarts used up" in message


def test_more_envs_than_the_machine_can_run_are_refused_before_any_starts(monkeypatch):
    from gitsr.rl import ReplayDataModule

    def no_process(self, i):
        raise AssertionError("a worker process was started")

    monkeypatch.setattr(EnvWorkers, "_start", no_process)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)  # a 2-core machine
    for make in (lambda: EnvWorkers(gitsr.ENV_ID, {}, n=10_000), lambda: ReplayDataModule(num_envs=10_000)):
        with pytest.raises(ValueError, match="num_envs=10000 is more envs than this machine can run: at most"):
            make()
    from gitsr.rl.workers import MAX_ENVS_PER_CPU

    with pytest.raises(ValueError, match=f"at most {MAX_ENVS_PER_CPU} per CPU core \\({2 * MAX_ENVS_PER_CPU} on its 2\\)"):
        ReplayDataModule(num_envs=2 * MAX_ENVS_PER_CPU + 1)
    ReplayDataModule(num_envs=2 * MAX_ENVS_PER_CPU)  # at the bound: allowed (workers start only in setup)
