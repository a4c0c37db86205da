"""Task configurations: typed, frozen, checked in one place, unknown keys refused with the known ones named."""

import dataclasses
import inspect

import pytest

from gitsr.envs import HighwayMergeEnv, HighwayOffRampEnv, check_env_args
from gitsr.envs.config import MergeConfig, OffRampConfig, TaskConfig


def test_shared_fields_are_declared_once():
    shared = {f.name for f in dataclasses.fields(TaskConfig)}
    own = {cls: {f.name for f in dataclasses.fields(cls)} - shared for cls in (OffRampConfig, MergeConfig)}
    assert own[OffRampConfig] == {"cav_exits", "exits", "intention_length", "w_intention"}  # w_success: shared
    assert own[MergeConfig] == {"n_ramp_cavs", "n_ramp_hdvs", "merge_x", "accel_length", "ramp_length", "w_merge"}


def test_frozen_and_converted():
    cfg = OffRampConfig(exits=[200, 300.5], sumo_args=["--no-internal-links"], n_hdvs=6)
    assert cfg.exits == (200.0, 300.5) and type(cfg.exits[0]) is float and cfg.sumo_args == ("--no-internal-links",)
    assert cfg.exit_of_cav == (1, 1, 2, 2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_hdvs = 3  # type: ignore[misc]


@pytest.mark.parametrize("cls, key, hint", [
    (OffRampConfig, "n_hdv", "did you mean 'n_hdvs'"),
    (MergeConfig, "merge_xx", "did you mean 'merge_x'"),
    (OffRampConfig, "zzz", ""),
])
def test_an_unknown_key_is_refused_naming_the_known_ones(cls, key, hint):
    with pytest.raises(ValueError, match=rf"takes no argument '{key}'") as err:
        cls.from_kwargs({key: 1})
    message = str(err.value)
    assert "n_cavs, n_hdvs" in message and "sumo_backend" in message and "\n" not in message
    if hint:
        assert hint in message


def test_the_env_refuses_an_unknown_keyword_before_building_anything(tmp_path):
    with pytest.raises(ValueError, match="HighwayOffRampEnv takes no argument 'w_merge'"):
        HighwayOffRampEnv(w_merge=1.0, network_cache=tmp_path / "nets")
    assert not (tmp_path / "nets").exists()
    with pytest.raises(ValueError, match="HighwayMergeEnv takes a MergeConfig, got a OffRampConfig"):
        HighwayMergeEnv(OffRampConfig())
    with pytest.raises(ValueError, match=r"gitsr/HighwayMerge-v0 \(HighwayMergeEnv\) takes no argument 'exits'"):
        check_env_args("gitsr/HighwayMerge-v0", {"exits": [100.0]})


def test_relations_are_checked_in_the_configuration():
    with pytest.raises(ValueError, match="cav_exits must give an exit in 1..2 for each of the 2 CAVs"):
        OffRampConfig(n_cavs=2, cav_exits=(1, 3))
    with pytest.raises(ValueError, match="n_ramp_cavs must be in 0..n_cavs=2"):
        MergeConfig(n_cavs=2, n_ramp_cavs=3)
    with pytest.raises(ValueError, match="cav_depart_speed must be at most v_max=8.0"):
        TaskConfig(v_max=8.0)
    with pytest.raises(ValueError, match=r"cav_safety must be one of \['off', 'shield', 'sumo'\], got 'on'"):
        TaskConfig(cav_safety="on")
    with pytest.raises(ValueError, match="action_mask must be true or false, got 1"):
        TaskConfig(action_mask=1)
    with pytest.raises(ValueError, match="shield_hdv_cut_in='ahead' is a rule of the shield: it needs "
                                         "cav_safety='shield', got cav_safety='off'"):
        TaskConfig(shield_hdv_cut_in="ahead")
    with pytest.raises(ValueError,
                       match=r"shield_hdv_cut_in must be one of \['ahead', 'ahead_left', 'all', 'none'\], got False"):
        TaskConfig(cav_safety="shield", shield_hdv_cut_in=False)
    assert TaskConfig(cav_safety="shield", shield_hdv_cut_in="none").shield_hdv_cut_in == "none"
    # replacing a field checks the whole configuration again
    with pytest.raises(ValueError, match="cav_exits must give an exit"):
        OffRampConfig.from_kwargs({"n_cavs": 3}, base=OffRampConfig(cav_exits=(1, 2, 1, 2)))


def test_an_env_from_a_configuration(make_env):
    env = make_env(n_cavs=2, n_hdvs=1)
    base = env.config
    assert isinstance(base, OffRampConfig) and (base.n_cavs, base.n_hdvs) == (2, 1) and env.n_cavs == 2
    other = HighwayOffRampEnv(base, n_hdvs=0)
    try:
        assert other.config == dataclasses.replace(base, n_hdvs=0) and other.n_hdvs == 0 and env.n_hdvs == 1
    finally:
        other.close()


def test_the_constructor_signature_lists_every_field():
    for env, cfg in ((HighwayOffRampEnv, OffRampConfig), (HighwayMergeEnv, MergeConfig)):
        params = inspect.signature(env).parameters
        assert list(params)[1:] == cfg.field_names()
        assert params["config"].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
        assert {k: p.default for k, p in params.items() if k != "config"} == {
            f.name: f.default for f in dataclasses.fields(cfg)}


def test_a_configuration_through_make_and_gymnasium(tmp_path):
    import gymnasium as gym

    import gitsr.envs

    gitsr.envs.register_envs()
    cfg = OffRampConfig(n_cavs=2, n_hdvs=1, network_cache=tmp_path)
    for env in (gitsr.envs.make("gitsr/HighwayOffRamp-v0", config=cfg, n_hdvs=0),
                gym.make("gitsr/HighwayOffRamp-v0", config=cfg, n_hdvs=0).unwrapped):
        try:
            assert env.config == dataclasses.replace(cfg, n_hdvs=0)
        finally:
            env.close()


def test_the_training_only_weights_are_every_shared_reward_weight_off_by_default():
    # a new success bonus or shaping term must be zeroed wherever a policy is scored under its task's own reward
    from gitsr.envs.config import TRAINING_ONLY

    off = {f.name for cls in (TaskConfig, OffRampConfig, MergeConfig) for f in dataclasses.fields(cls)
           if f.name.startswith("w_") and f.default == 0.0}
    assert set(TRAINING_ONLY) == off
    weighted = {f.name for cls in (OffRampConfig, MergeConfig) for f in dataclasses.fields(cls)
                if f.name.startswith("w_") and f.default != 0.0}
    assert weighted == {"w_speed", "w_collision", "w_intention", "w_merge"}  # the paper's terms stay


@pytest.mark.parametrize("trained, zeroed", [
    (None, {"w_success", "w_route", "w_progress"}),
    ({}, {"w_success", "w_route"}),
    ({"w_success": 1000.0, "w_route": 10.0}, {"w_success", "w_route"}),
    ({"w_progress": 20.0}, {"w_success", "w_route", "w_progress"}),
    ({"w_progress": 0.0, "n_hdvs": 6}, {"w_success", "w_route"}),
])
def test_the_task_reward_zeroes_the_training_only_weights(trained, zeroed):
    from gitsr.envs.config import TRAINING_ONLY, task_reward

    got = task_reward(trained)
    assert set(got) == zeroed and all(v == 0.0 for v in got.values())
    # the task's own reward: what the checkpoint trained with, under task_reward(it), has every training-only weight
    # 0, those it names and those it leaves alone (they were 0 already)
    cfg = OffRampConfig(**{**(trained or {}), **task_reward(trained)})
    assert all(getattr(cfg, k) == 0.0 for k in TRAINING_ONLY)
