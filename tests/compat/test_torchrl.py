"""TorchRL's own ``PettingZooWrapper``, ``GymWrapper`` and spec checker on the gitsr envs, unmodified and with
no adapter: all CAVs in one group, a random rollout to the episode's end (real SUMO, one env at a time)."""

import pytest
import torch
from torchrl.envs import GymWrapper, PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import gitsr.envs
from gitsr.envs.parallel import CavParallelEnv

SMALL = dict(n_hdvs=2, max_episode_steps=30)
INFO_KEYS = {"status", "reward_speed", "reward_collision", "metrics_success_rate", "metrics_collisions",
             "metrics_mean_speed", "metrics_return"}

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested using version:UserWarning")


@pytest.fixture
def make_view(make_parallel_env, make_merge_env):
    def make(task: str, **kwargs):
        if task == "offramp":
            return make_parallel_env(**SMALL, **kwargs)
        return CavParallelEnv(make_merge_env(**SMALL, **kwargs))

    return make


@pytest.mark.parametrize("task, action_mask, categorical", [
    ("offramp", True, True), ("merge", True, False), ("offramp", False, True), ("merge", False, True)])
def test_pettingzoo_wrapper_one_group_rollout_to_the_episodes_end(make_view, task, action_mask, categorical):
    view = make_view(task, action_mask=action_mask)
    env = PettingZooWrapper(env=view, use_mask=True, done_on_any=False, categorical_actions=categorical, seed=0)
    assert env.group_map == {"cav": ["cav_0", "cav_1", "cav_2", "cav_3"]}  # one group, not one per CAV
    check_env_specs(env, seed=0)  # TorchRL's own check of the data against the specs built from the reset

    torch.manual_seed(0)
    data = env.rollout(1000)  # random actions (of the masked spec) until the root done
    steps = data.shape[0]
    assert 1 < steps <= 30
    done = data["next", "done"].squeeze(-1)
    assert done[-1] and not done[:-1].any()  # not at the first CAV's exit: done_on_any=False
    assert data["next", "cav", "done"][-1].all()

    terms = INFO_KEYS | {"reward_intention" if task == "offramp" else "reward_merge"}
    assert set(data["next", "cav", "info"].keys()) == terms
    # the final step's infos of the agents live in it are the episode's metrics
    live = data["cav", "mask"][-1]
    assert live.any()
    metrics = view.env.episode_metrics()
    for name, value in metrics.items():
        got = data["next", "cav", "info", f"metrics_{name}"][-1][live]
        torch.testing.assert_close(got, torch.full_like(got, value))

    if action_mask:
        mask, action = data["cav", "action_mask"], data["cav", "action"]
        assert mask.shape == (steps, 4, 9) and mask.dtype == torch.bool and not mask.all()
        taken = mask.gather(-1, action.unsqueeze(-1)).squeeze(-1) if categorical else (mask & action.bool()).any(-1)
        assert taken.all()  # every sampled action was an allowed one
    else:
        assert "action_mask" not in data["cav"].keys()


@pytest.mark.parametrize("action_mask", [False, True])
@pytest.mark.parametrize("env_id", ["gitsr/HighwayOffRamp-v0", "gitsr/HighwayMerge-v0"])
def test_gym_wrapper_on_the_gymnasium_task(tmp_path_factory, env_id, action_mask):
    """TorchRL's GymWrapper on the task itself (one MultiDiscrete action for all CAVs): its spec conversion
    takes every observation key (the (V, V) adjacency and the (n_cavs, 9) action mask are Boxes since it
    refused 2-D MultiBinary spaces)."""
    task = gitsr.envs.make(env_id, network_cache=tmp_path_factory.getbasetemp() / "networks", action_mask=action_mask,
                           **SMALL)
    try:
        env = GymWrapper(task)
        check_env_specs(env, seed=0)
        assert env.observation_spec["adjacency"].dtype == torch.int8
        torch.manual_seed(0)
        data = env.rollout(1000)
        assert 1 < data.shape[0] <= 30 and data["next", "done"][-1].item()
    finally:
        task.close()
