"""Stable-Baselines3's own env checker and PPO on the gitsr gymnasium tasks, unmodified and with no wrapper
(real SUMO, one env at a time: libsumo runs one simulation per process)."""

import warnings

import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env

import gitsr.envs
from gitsr.envs import ENV_ID, MERGE_ENV_ID

SMALL = dict(n_hdvs=2, max_episode_steps=30)
# what SB3 says of any observation that is not a flat vector or an image; the grids and matrices are so by
# design (the gitsr models read them as such; SB3's MultiInputPolicy flattens them)
SHAPE_ADVICE = ("unconventional shape", "is an image", "image space as channels-last", "minimal resolution for an image")


@pytest.fixture
def make(tmp_path_factory):
    made = []

    def build(env_id, **kwargs):
        env = gitsr.envs.make(env_id, network_cache=tmp_path_factory.getbasetemp() / "networks", **SMALL, **kwargs)
        made.append(env)
        return env

    yield build
    for env in made:
        env.close()


@pytest.mark.parametrize("env_id", [ENV_ID, MERGE_ENV_ID])
@pytest.mark.parametrize("action_mask", [False, True])
def test_check_env_passes(make, env_id, action_mask):
    env = make(env_id, action_mask=action_mask)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # raises on any break of the API SB3 relies on; also steps through DummyVecEnv
    other = [str(w.message) for w in caught if not any(s in str(w.message) for s in SHAPE_ADVICE)]
    assert other == []  # no advice but that on observation shapes (no unsupported space, no NaN, ...)
    assert any("adjacency" in str(w.message) for w in caught)  # the (V, V) Box is checked as a Box now


def test_ppo_learns_a_few_steps_on_one_env(make):
    env = make(ENV_ID)
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=32, seed=0, device="cpu")
    model.learn(64)
    assert model.num_timesteps == 64
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (4,) and env.action_space.contains(action)
