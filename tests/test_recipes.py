"""Every recipe builds, and its Q-network runs on observations of the env's layout."""

from pathlib import Path

import pytest
import torch

from gitsr.cli import lightning_cli
from gitsr.rl import MADQN, ReplayDataModule
from tests.helpers import obs_batch

RECIPES = sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml"))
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
