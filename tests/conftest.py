import os

import pytest

# W&B stays off in the tests; the one test of offline runs turns it back on in its own subprocess
os.environ["WANDB_MODE"] = "disabled"


def _env_factory(class_name: str):
    """A fixture that builds ``gitsr.envs.<class_name>(**kwargs)`` envs with a per-session network cache
    and closes them after the test (libsumo: one simulation per process)."""

    @pytest.fixture
    def make(tmp_path_factory):
        import gitsr.envs

        cls, made = getattr(gitsr.envs, class_name), []
        cache = tmp_path_factory.getbasetemp() / "networks"

        def build(**kwargs):
            kwargs.setdefault("network_cache", cache)
            env = cls(**kwargs)
            made.append(env)
            return env

        yield build
        for env in made:
            env.close()

    return make


make_env = _env_factory("HighwayOffRampEnv")
make_parallel_env = _env_factory("HighwayOffRampParallelEnv")
make_merge_env = _env_factory("HighwayMergeEnv")
