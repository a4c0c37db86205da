import os

import pytest

# W&B stays off in the tests; the one test of offline runs turns it back on in its own subprocess
os.environ["WANDB_MODE"] = "disabled"


@pytest.fixture
def make_env(tmp_path_factory):
    """Create HighwayOffRampEnv instances that are closed after the test (libsumo: one per process)."""
    from gitsr.envs import HighwayOffRampEnv

    made = []
    cache = tmp_path_factory.getbasetemp() / "networks"

    def make(**kwargs):
        kwargs.setdefault("network_cache", cache)
        env = HighwayOffRampEnv(**kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()
