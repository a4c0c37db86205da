"""More than one env in a process: libsumo for the first, a TraCI connection to a SUMO of its own for the
others (``sumo_backend="auto"``), the same episodes on both; and the ecosystem's own code that makes two envs
in one process (gymnasium's full env checker, SyncVectorEnv, RecordEpisodeStatistics, RecordVideo)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gitsr
from gitsr.envs import make
from gitsr.envs.sumo import LibsumoSession, SumoError

TASKS = list(gitsr.envs.TASKS)
SMALL = {"n_hdvs": 4, "max_episode_steps": 40}


def _same(a, b) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _same_info(a, b) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], dict):
            assert a[k] == b[k], k
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("env_id", TASKS)
def test_two_envs_in_one_process_drive_the_same_episode(env_id, tmp_path):
    first = make(env_id, network_cache=tmp_path, sumo_backend="libsumo", **SMALL)
    second = make(env_id, network_cache=tmp_path, **SMALL)  # auto: libsumo is taken, so TraCI
    try:
        obs_a, info_a = first.reset(seed=5)
        obs_b, info_b = second.reset(seed=5)
        assert (first._session.backend, second._session.backend) == ("libsumo", "traci")
        _same(obs_a, obs_b)
        rng = np.random.default_rng(0)
        for _ in range(SMALL["max_episode_steps"]):
            action = rng.integers(0, 9, first.n_cavs)
            *out_a, info_a = first.step(action)
            *out_b, info_b = second.step(action)
            _same(out_a[0], out_b[0])
            assert out_a[1:] == out_b[1:]  # reward, terminated, truncated, to the last bit
            _same_info(info_a, info_b)
            if out_a[2] or out_a[3]:
                break
        assert "metrics" in info_b
        # SUMO's own state through each env's API: the same vehicles at the same places
        ids = first.sumo.vehicle.getIDList()
        assert ids == second.sumo.vehicle.getIDList()
        for vid in ids:
            assert first.sumo.vehicle.getPosition(vid) == second.sumo.vehicle.getPosition(vid)
    finally:
        first.close()
        second.close()


def test_traci_alone_ends_its_sumo_on_close_and_reloads_between_episodes(tmp_path):
    env = make(gitsr.ENV_ID, sumo_backend="traci", network_cache=tmp_path, **SMALL)
    env.reset(seed=0)
    proc = env._session._proc
    assert env._session.backend == "traci" and LibsumoSession.holder() is not env  # it holds no libsumo
    env.step(np.full(4, 4))
    env.reset(seed=1)  # loaded into the same SUMO process
    assert env._session._proc is proc and proc.poll() is None
    env.close()
    assert proc.poll() is not None  # its SUMO ended
    with pytest.raises(RuntimeError, match="closed"):
        env.reset(seed=0)


def test_sumo_refusing_an_option_on_traci_names_its_reason(tmp_path):
    env = make(gitsr.ENV_ID, sumo_backend="traci", sumo_args=["--no-such-option", "1"], network_cache=tmp_path)
    try:
        with pytest.raises(SumoError, match="no-such-option"):
            env.reset(seed=0)
    finally:
        env.close()


def test_a_bad_backend_is_refused():
    with pytest.raises(ValueError, match=r"sumo_backend must be one of \['auto', 'libsumo', 'traci'\]"):
        make(gitsr.ENV_ID, sumo_backend="socket")


@pytest.mark.parametrize("env_id", TASKS)
def test_gymnasiums_full_env_checker_passes(env_id, tmp_path):
    # through gymnasium.make, so that its render check can make a second env (from the spec) while the
    # first is open
    env = gym.make(env_id, network_cache=tmp_path, render_mode="rgb_array", n_hdvs=4)
    try:
        check_env(env.unwrapped)
    finally:
        env.close()


def test_sync_vector_env_and_episode_statistics(tmp_path):
    fns = [lambda: gym.wrappers.RecordEpisodeStatistics(make(gitsr.MERGE_ENV_ID, network_cache=tmp_path, **SMALL))
           for _ in range(2)]
    envs = gym.vector.SyncVectorEnv(fns)
    try:
        envs.reset(seed=[0, 1])
        envs.action_space.seed(0)
        # each env's first episode, wherever it ends: one may end early (all CAVs gone) and autoreset meanwhile
        ended, lengths = np.zeros(2, dtype=bool), np.zeros(2)
        for _ in range(SMALL["max_episode_steps"]):
            _, _, terminated, truncated, infos = envs.step(envs.action_space.sample())
            now = terminated | truncated
            if now.any():
                assert "episode" in infos and (infos["_episode"] == now).all()
                first = now & ~ended
                lengths[first] = infos["episode"]["l"][first]
            ended |= now
            if ended.all():
                break
        assert ended.all() and (lengths > 0).all(), (ended, lengths)
    finally:
        envs.close()


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(make(gitsr.ENV_ID, render_mode="rgb_array", network_cache=tmp_path,
                                        n_hdvs=2, max_episode_steps=6), str(tmp_path / "videos"))
    try:
        env.reset(seed=0)
        for _ in range(6):
            *_, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                break
    finally:
        env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


@pytest.mark.parametrize("env_id", TASKS)
def test_pettingzoo_parallel_seed_test(env_id, tmp_path):
    from pettingzoo.test import parallel_seed_test

    from gitsr.envs import CavParallelEnv

    # it makes two envs and steps them side by side: the same seed must give the same episode
    parallel_seed_test(lambda: CavParallelEnv(make(env_id, network_cache=tmp_path, n_hdvs=4, max_episode_steps=20)))


def test_sb3_ppo_learns_through_a_dummy_vec_env_of_two(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    envs = DummyVecEnv([lambda: make(gitsr.ENV_ID, network_cache=tmp_path, **SMALL) for _ in range(2)])
    try:
        model = PPO("MultiInputPolicy", envs, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
        model.learn(64)
        backends = [env._session.backend for env in envs.envs]
        assert "traci" in backends and model.num_timesteps >= 64  # the second env at least: libsumo was taken
    finally:
        envs.close()
