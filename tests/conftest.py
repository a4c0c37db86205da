import os

import pytest

# W&B stays off in the tests; the one test of offline runs turns it back on in its own subprocess
os.environ["WANDB_MODE"] = "disabled"


def _closing_factory(tmp_path_factory, cls):
    """Build ``cls(**kwargs)`` envs with a per-session network cache; close them all after the test."""
    made = []
    cache = tmp_path_factory.getbasetemp() / "networks"

    def make(**kwargs):
        kwargs.setdefault("network_cache", cache)
        env = cls(**kwargs)
        made.append(env)
        return env

    return make, made


@pytest.fixture
def make_env(tmp_path_factory):
    """Create HighwayOffRampEnv instances that are closed after the test (libsumo: one per process)."""
    from gitsr.envs import HighwayOffRampEnv

    make, made = _closing_factory(tmp_path_factory, HighwayOffRampEnv)
    yield make
    for env in made:
        env.close()


@pytest.fixture
def make_parallel_env(tmp_path_factory):
    """The same for the PettingZoo view, HighwayOffRampParallelEnv."""
    from gitsr.envs import HighwayOffRampParallelEnv

    make, made = _closing_factory(tmp_path_factory, HighwayOffRampParallelEnv)
    yield make
    for env in made:
        env.close()


@pytest.fixture
def make_merge_env(tmp_path_factory):
    """The same for the on-ramp merge task, HighwayMergeEnv."""
    from gitsr.envs import HighwayMergeEnv

    make, made = _closing_factory(tmp_path_factory, HighwayMergeEnv)
    yield make
    for env in made:
        env.close()
