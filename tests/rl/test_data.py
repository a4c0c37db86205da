import numpy as np
import pytest

from gitsr.rl import ReplayBuffer, ReplayDataModule
from gitsr.rl.data import TRAIN_SEED_OFFSET


def short_fit(tmp_path, recipe: str, *args: str, epochs: int = 2):
    """A real fit of ``recipe`` on SUMO: 60 warm-up steps, a 2000-transition buffer, ``epochs`` episodes."""
    from gitsr.cli import lightning_cli

    cli = lightning_cli(["--config", recipe, "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}",
                         f"--trainer.max_epochs={epochs}", "--trainer.enable_progress_bar=false",
                         "--trainer.enable_checkpointing=false", "--data.warmup_steps=60", "--data.buffer_size=2000",
                         *args], run=False)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    return cli


def test_epsilon_falls_linearly_then_stays():
    dm = ReplayDataModule(epsilon_start=0.99, epsilon_end=0.001, epsilon_decay_steps=40_000)
    for steps, want in ((0, 0.99), (20_000, (0.99 + 0.001) / 2), (40_000, 0.001), (90_000, 0.001)):
        dm.env_steps = steps
        assert dm.epsilon == pytest.approx(want)


def test_state_dict_round_trip_continues_the_streams():
    a = ReplayDataModule(seed=3)
    a.env_steps, a.episodes = 1234, 17
    a.rng.random(5), a.next_episode_seed()
    b = ReplayDataModule(seed=99)
    b.load_state_dict(a.state_dict())
    assert (b.env_steps, b.episodes, b.epsilon) == (1234, 17, a.epsilon)
    assert b.next_episode_seed() == a.next_episode_seed()
    np.testing.assert_array_equal(b.rng.random(4), a.rng.random(4))


def test_training_seeds_stay_above_evaluation_seeds():
    dm = ReplayDataModule(seed=0)
    seeds = [dm.next_episode_seed() for _ in range(1000)]
    assert min(seeds) >= TRAIN_SEED_OFFSET and max(seeds) < 2 * TRAIN_SEED_OFFSET


def test_warm_up_fills_the_buffer_with_random_steps_without_moving_the_schedule(make_env):
    dm = ReplayDataModule(warmup_steps=150, seed=0)
    dm.env = make_env()
    dm.buffer = ReplayBuffer(1000, dm.env.observation_space, ["agent_mask"], n_agents=4, seed=0)
    dm.warm_up()
    assert len(dm.buffer) == 150 and dm.env_steps == 0
    actions = dm.buffer.action[:150]
    assert actions.min() == 0 and actions.max() == 8
    dm.warm_up()  # already warm: nothing more
    assert len(dm.buffer) == 150


@pytest.mark.parametrize("kwargs, match", [
    ({"batch_size": 0}, "batch_size"), ({"train_every": 0}, "train_every"), ({"warmup_steps": -1}, "warmup"),
    ({"epsilon_start": 0.1, "epsilon_end": 0.5}, "epsilon"),
])
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReplayDataModule(**kwargs)


def test_a_buffer_smaller_than_a_batch_is_refused():
    with pytest.raises(ValueError, match=r"buffer_size \(10\) must hold at least one batch \(batch_size=32\)"):
        ReplayDataModule(buffer_size=10, batch_size=32)
    ReplayDataModule(buffer_size=32, batch_size=32)  # exactly one batch is fine


def test_check_model_names_a_width_that_does_not_fit_the_env(tmp_path):
    from gitsr.encoders import TokenMLP
    from gitsr.models import FeatureListBranch, QNetwork
    from gitsr.rl import MADQN

    def module(in_dim):
        return MADQN(QNetwork([FeatureListBranch(TokenMLP(in_dim, out_dim=8))], head_hidden=[8]))

    dm = ReplayDataModule(env_kwargs={"n_hdvs": 6, "network_cache": str(tmp_path)})
    try:
        dm.check_model(module(110))  # with 6 HDVs the feature list has 110 values per CAV
        with pytest.raises(ValueError, match="in_dim: 110"):
            dm.check_model(module(150))
    finally:
        dm.teardown("fit")


def test_n_step_transitions_are_stored_with_their_discounts(tmp_path, monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).parents[2])
    cli = short_fit(tmp_path, "quick", "--data.n_step=3")
    buf = cli.datamodule.buffer
    discounts = set(np.round(buf.discount[: len(buf)].astype(np.float64), 6).tolist())
    gamma = cli.model.gamma
    assert discounts <= {round(gamma, 6), round(gamma**2, 6), round(gamma**3, 6)}
    assert round(gamma**3, 6) in discounts  # full windows
    assert cli.trainer.global_step > 0 and "discount" in buf.sample(4)


def test_prioritized_replay_trains_and_moves_priorities(tmp_path, monkeypatch):
    from pathlib import Path

    from gitsr.rl.prioritized import PrioritizedReplayBuffer

    monkeypatch.chdir(Path(__file__).parents[2])
    cli = short_fit(tmp_path, "quick", "--data.prioritized=true", "--data.beta_steps=100")
    dm = cli.datamodule
    assert isinstance(dm.buffer, PrioritizedReplayBuffer) and cli.trainer.global_step > 0
    priorities = dm.buffer.tree.get(np.arange(len(dm.buffer)))
    assert len(set(np.round(priorities, 6))) > 10  # updated from TD errors, not all the initial maximum
    assert dm.beta == 1.0 and dm.buffer.beta <= 1.0  # annealed over beta_steps


def test_masked_training_stores_the_masks_and_acts_within_them(tmp_path, monkeypatch):
    from pathlib import Path

    from gitsr.envs.actions import LAT_KEEP, LON_DECELERATE, compose

    monkeypatch.chdir(Path(__file__).parents[2])
    cli = short_fit(tmp_path, "gitsr_plus", "--data.epsilon_decay_steps=20")
    buf = cli.datamodule.buffer
    n = len(buf)
    masks, actions = buf.obs["action_mask"][:n], buf.action[:n]
    assert masks[:, :, compose(LAT_KEEP, LON_DECELERATE)].all() and (masks == 0).any()  # some actions were masked
    present = buf.obs["agent_mask"][:n].astype(bool)
    warm = np.arange(n) < 60  # warm-up steps are random over all 9 actions; trained ones over the allowed
    taken = np.take_along_axis(masks, actions[..., None], -1)[..., 0].astype(bool)
    assert taken[~warm][present[~warm]].all()
    assert not taken[warm][present[warm]].all()


def test_masking_without_the_env_masks_is_refused(tmp_path):
    from gitsr.cli import lightning_cli

    cli = lightning_cli(["--config", "gitsr_plus", "--trainer.logger=false", "--data.env_kwargs={}",
                         f"--trainer.default_root_dir={tmp_path}"], run=False)
    try:
        with pytest.raises(ValueError, match="set data.env_kwargs.action_mask: true"):
            cli.datamodule.check_model(cli.model)
    finally:
        cli.datamodule.teardown("fit")


def test_per_cav_rewards_are_stored_per_cav(tmp_path, monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).parents[2])
    cli = short_fit(tmp_path, "quick", "--data.per_cav_reward=true", epochs=1)
    buf = cli.datamodule.buffer
    rewards = buf.reward[: len(buf)]
    assert rewards.shape == (len(buf), 4) and cli.trainer.global_step > 0
    assert (rewards.max(1) - rewards.min(1) > 0.1).any()  # CAVs got different rewards
    assert buf.sample(3)["reward"].shape == (3, 4)


def test_per_cav_rewards_on_a_task_without_them_are_refused(tmp_path):
    dm = ReplayDataModule(per_cav_reward=True, env_kwargs={"network_cache": str(tmp_path)})
    with pytest.raises(ValueError, match="per_cav_reward needs each CAV's own reward"):
        dm.reward_of(1.0, {})  # an env whose info has no "cav_reward"
    assert ReplayDataModule().reward_of(1.0, {}) == 1.0
