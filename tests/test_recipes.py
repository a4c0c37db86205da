"""Every recipe builds, and its Q-network runs on observations of the env's layout."""

import pytest
import torch

from gitsr.cli import lightning_cli
from gitsr.rl import MADQN, ReplayDataModule
from gitsr.testing import obs_batch

from gitsr import recipes

RECIPES = [recipes.FOLDER / f"{name}.yaml" for name in recipes.names()]
PAPER = {"gitsr", "gitsr_scenecentric", "madqn", "madqn_scene", "madqn_scene_scenecentric", "madqn_transformer",
         "madqn_transformer_scenecentric"}


def test_the_paper_methods_have_recipes():
    assert PAPER <= {p.stem for p in RECIPES}


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_recipe_instantiates_and_runs(recipe, tmp_path):
    cli = lightning_cli(["--config", str(recipe), "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}"],
                        run=False)
    assert isinstance(cli.model, MADQN) and isinstance(cli.datamodule, ReplayDataModule)
    assert cli.trainer.gradient_clip_val == 10.0
    q = cli.model(obs_batch(2))
    assert q.shape == (2, 4, 9) and torch.isfinite(q).all()
    assert cli.model.gamma == 0.9 and cli.datamodule.batch_size == 32  # Table II


def test_scene_centric_recipes_read_the_scene_grid():
    cli = lightning_cli(["--config", str(RECIPES[0].with_name("gitsr_scenecentric.yaml")), "--trainer.logger=false"],
                        run=False)
    assert "scene_grid" in cli.model.obs_keys and "agent_grid" not in cli.model.obs_keys


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_recipes_compose_to_table_ii(name):
    """defaults.yaml + the method's file give the paper's settings (Table II, "Implementation details")."""
    cli = lightning_cli(["--config", name, "--trainer.logger=false"], run=False)
    dm, model, trainer = cli.datamodule, cli.model, cli.trainer
    assert trainer.max_epochs == 3000 and trainer.gradient_clip_val == 10.0
    assert (dm.warmup_steps, dm.batch_size, dm.buffer_size) == (20000, 32, 1_000_000)
    assert (dm.epsilon_start, dm.epsilon_end, dm.epsilon_decay_steps) == (0.99, 0.001, 40000)
    assert model.gamma == 0.9 and model.double_dqn is False and model.target_sync_every == 500
    assert cli.config["model"]["optimizer"]["init_args"]["lr"] == 1e-4
    assert dm.env_id == "gitsr/HighwayOffRamp-v0" and dm.env_kwargs == {}


def test_a_recipe_by_name_or_by_path_is_the_same(tmp_path):
    by_name = lightning_cli(["--config", "madqn", "--trainer.logger=false"], run=False)
    by_path = lightning_cli(["--config", str(recipes.FOLDER / "madqn.yaml"), "--trainer.logger=false"], run=False)
    assert by_name.config == by_path.config


SETTINGS = {
    "n_hdvs=6": ("gitsr/HighwayOffRamp-v0", {"n_hdvs": 6}),
    "n_lanes=4": ("gitsr/HighwayOffRamp-v0", {"n_lanes": 4}),
    "n_cavs=8": ("gitsr/HighwayOffRamp-v0", {"n_cavs": 8}),
    "merge": ("gitsr/HighwayMerge-v0", {}),
}


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("recipe", [p.stem for p in RECIPES])
def test_every_recipe_trains_unchanged_on_other_env_arguments_and_the_merge_task(recipe, setting, tmp_path):
    """The recipe file as shipped, only data.env_id / data.env_kwargs changed: a real short fit on SUMO."""
    env_id, kwargs = SETTINGS[setting]
    cli = lightning_cli(["--config", recipe, "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}",
                         "--trainer.max_epochs=1", "--trainer.enable_progress_bar=false",
                         "--trainer.enable_model_summary=false", "--trainer.enable_checkpointing=false",
                         f"--data.env_id={env_id}", f"--data.env_kwargs={kwargs}", "--data.warmup_steps=40",
                         "--data.buffer_size=500", "--data.batch_size=8", "--data.epsilon_decay_steps=50"],
                        run=False)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    assert cli.trainer.global_step > 0 and cli.datamodule.episodes == 1
    n_cavs = kwargs.get("n_cavs", 4)
    assert cli.model.q_network.n_actions == 9 and cli.datamodule.env is None  # closed after the fit
    stored = {k: torch.from_numpy(v[:2]) for k, v in cli.datamodule.buffer.obs.items()}  # two real observations
    q = cli.model.q_network(stored)
    assert q.shape == (2, n_cavs, 9) and torch.isfinite(q).all()
