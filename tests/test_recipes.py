"""Every recipe builds, and its Q-network runs on observations of the env's layout."""

import pytest
import torch

from gitsr.cli import lightning_cli
from gitsr.rl import MADQN, MAPPO, QMIX, ReplayDataModule, RolloutDataModule
from gitsr.testing import obs_batch

from gitsr import recipes

RECIPES = [recipes.FOLDER / f"{name}.yaml" for name in recipes.names()]
PAPER = {"gitsr", "gitsr_scenecentric", "madqn", "madqn_scene", "madqn_scene_scenecentric", "madqn_transformer",
         "madqn_transformer_scenecentric"}


def test_the_paper_methods_have_recipes():
    assert PAPER <= {p.stem for p in RECIPES}


#: the recipes of on-policy learners (the others train from a replay buffer)
ON_POLICY = {"mappo", "mappo_quick", "ippo", "ippo_quick"}


def _kind(name: str) -> tuple[type, type]:
    if name in ON_POLICY:
        return MAPPO, RolloutDataModule
    return (QMIX if name.split("_")[0] in ("qmix", "vdn") else MADQN), ReplayDataModule


def test_every_learner_has_a_recipe_and_a_quick_one():
    names = {p.stem for p in RECIPES}
    assert {"quick", "qmix", "qmix_quick", "vdn", "vdn_quick", "mappo", "mappo_quick", "ippo", "ippo_quick"} <= names


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_recipe_instantiates_and_runs(recipe, tmp_path):
    """Every recipe builds its learner and experience, and its network gives each CAV's action values or
    logits on observations of the env's layout."""
    cli = lightning_cli(["--config", str(recipe), "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}"],
                        run=False)
    learner, data = _kind(recipe.stem)
    assert type(cli.model) is learner and type(cli.datamodule) is data
    assert cli.trainer.gradient_clip_val == 10.0
    q = cli.model(obs_batch(2))
    assert q.shape == (2, 4, 9) and torch.isfinite(q).all()
    if recipe.stem in PAPER:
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
    assert cli.config["model"]["class_path"] == "gitsr.rl.MADQN" and type(model).__name__ == "MADQN"
    assert cli.config["model"]["init_args"]["optimizer"]["init_args"]["lr"] == 1e-4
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


def _recipe_env_kwargs(recipe: str, env_id: str) -> dict:
    """The recipe's own env arguments that the task ``env_id`` takes (gitsr_plus: the action mask, and its
    success term only on the off-ramp task, which has it)."""
    import inspect

    import gymnasium as gym
    import yaml

    import gitsr  # noqa: F401

    data = yaml.safe_load((recipes.FOLDER / f"{recipe}.yaml").read_text()).get("data") or {}
    data = data.get("init_args", data) if "class_path" in data else data  # data: {class_path, init_args}
    entry = gym.spec(env_id).entry_point
    module, name = entry.split(":")
    params = inspect.signature(getattr(__import__(module, fromlist=[name]), name)).parameters
    return {k: v for k, v in (data.get("env_kwargs") or {}).items() if k in params}


def _fits() -> list[tuple[str, str]]:
    """Every recipe on both tasks: the merge task and 8 CAVs on the off-ramp task (the agent count is what a
    mixer or a critic over the scene depends on). The other layouts (HDVs, lanes: the grids' widths) with
    the paper's 7 methods, whose encoders every other recipe reuses."""
    pairs = [(p.stem, s) for p in RECIPES for s in ("merge", "n_cavs=8")]
    return pairs + [(name, s) for name in sorted(PAPER) for s in ("n_hdvs=6", "n_lanes=4")]


@pytest.mark.parametrize("recipe, setting", _fits())
def test_every_recipe_trains_unchanged_on_other_env_arguments_and_the_merge_task(recipe, setting, tmp_path):
    """The recipe file as shipped, only data.env_id / data.env_kwargs changed (and less experience): a real
    short fit on SUMO with updates."""
    env_id, kwargs = SETTINGS[setting]
    kwargs = {**_recipe_env_kwargs(recipe, env_id), **kwargs}
    on_policy = recipe in ON_POLICY
    less = (["--data.rollout_steps=16", "--data.minibatch_size=8", "--data.epochs=1"] if on_policy else
            ["--data.warmup_steps=40", "--data.buffer_size=500", "--data.batch_size=8",
             "--data.epsilon_decay_steps=50"])
    cli = lightning_cli(["--config", recipe, "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path}",
                         "--trainer.max_epochs=1", "--trainer.enable_progress_bar=false",
                         "--trainer.enable_model_summary=false", "--trainer.enable_checkpointing=false",
                         f"--data.env_id={env_id}", f"--data.env_kwargs={kwargs}", *less], run=False)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    assert cli.trainer.global_step > 0 and cli.datamodule.episodes == 1
    n_cavs = kwargs.get("n_cavs", 4)
    assert cli.datamodule.env is None  # closed after the fit
    if on_policy:  # two real observations of the last rollout
        stored = {k: torch.from_numpy(v[:2, 0]) for k, v in cli.datamodule.rollout.obs.items()}
    else:
        stored = {k: torch.from_numpy(v[:2]) for k, v in cli.datamodule.buffer.obs.items()}
    q = cli.model(stored)
    assert q.shape == (2, n_cavs, 9) and torch.isfinite(q).all()


def _transformer(config) -> list[dict]:
    """The init_args of every SceneTransformer in a printed config."""
    found = []

    def walk(node):
        if isinstance(node, dict):
            if node.get("class_path") == "gitsr.encoders.SceneTransformer":
                found.append(node["init_args"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(config)
    return found


@pytest.mark.parametrize("name", sorted(PAPER))
def test_print_config_of_paper_recipes_is_table_ii(name, capsys):
    """What ``gitsr fit --config NAME --print_config`` prints: Table II, and every non-paper component off."""
    import yaml

    from gitsr.cli import main

    with pytest.raises(SystemExit) as done:
        main(["fit", "--config", name, "--print_config"])
    assert done.value.code in (0, None)
    config = yaml.safe_load(capsys.readouterr().out)
    trainer, model = config["trainer"], config["model"]["init_args"]
    assert config["data"]["class_path"] == "gitsr.rl.ReplayDataModule"
    data = config["data"]["init_args"]
    assert config["model"]["class_path"] == "gitsr.rl.MADQN"  # the learner, by class path
    assert trainer["max_epochs"] == 3000  # training episodes
    assert (data["warmup_steps"], data["batch_size"], data["buffer_size"]) == (20000, 32, 1_000_000)
    assert model["optimizer"]["class_path"] == "torch.optim.Adam" and model["optimizer"]["init_args"]["lr"] == 1e-4
    assert model["gamma"] == 0.9
    assert (data["epsilon_decay_steps"], data["epsilon_start"], data["epsilon_end"]) == (40000, 0.99, 0.001)
    assert data["env_id"] == "gitsr/HighwayOffRamp-v0" and data["env_kwargs"] == {}  # w1, w2, w3 = 3, 9, 15: below
    for block in _transformer(config):  # 2 blocks, 4 heads, embedding 128, head dimension 32
        assert (block["depth"], block["heads"], block["embed_dim"], block["head_dim"]) == (2, 4, 128, 32)
    assert bool(_transformer(config)) == (name in {"gitsr", "gitsr_scenecentric", "madqn_transformer",
                                                   "madqn_transformer_scenecentric"})
    # the components the paper does not use stay off
    assert model["double_dqn"] is False and model["tau"] is None and model["action_masking"] is False
    assert model["q_network"]["init_args"].get("head") is None
    assert (data["n_step"], data["prioritized"], data["num_envs"]) == (1, False, 1)


def test_the_env_defaults_are_table_ii_weights():
    import inspect

    from gitsr.envs import HighwayOffRampEnv

    defaults = {k: p.default for k, p in inspect.signature(HighwayOffRampEnv).parameters.items()}
    assert (defaults["w_speed"], defaults["w_collision"], defaults["w_intention"]) == (3.0, 9.0, 15.0)
    assert defaults["cav_safety"] == "off" and defaults["action_mask"] is False


def _flatten(node, prefix=""):
    if isinstance(node, dict):
        out = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: node}


@pytest.mark.parametrize("variant, differs", [
    ("gitsr_plus_no_masking", {"model.action_masking": (True, False),
                               "data.env_kwargs.action_mask": (True, None)}),
    ("gitsr_plus_no_success", {"data.env_kwargs.w_success": (100.0, None)}),
    ("gitsr_plus_no_per_cav", {"data.per_cav_reward": (True, False)}),
    ("gitsr_plus_no_nstep", {"data.n_step": (3, 1)}),
    ("gitsr_plus_no_per", {"data.prioritized": (True, False), "data.beta_steps": (30000, None)}),
    ("gitsr_plus_no_double", {"model.double_dqn": (True, False)}),
    ("gitsr_plus_no_dueling", {"model.q_network.init_args.head.class_path": ("gitsr.models.DuelingHead", None),
                               "model.q_network.init_args.head.init_args.hidden": ([256], None),
                               "model.q_network.init_args.head_hidden": (None, [256])}),
])
def test_each_ablation_is_gitsr_plus_minus_one_component(variant, differs):
    import yaml

    from gitsr.experiments.grid import CONFIGS_DIR

    plus = _flatten(yaml.safe_load((recipes.FOLDER / "gitsr_plus.yaml").read_text()))
    other = _flatten(yaml.safe_load((CONFIGS_DIR / "plus_ablation" / f"{variant}.yaml").read_text()))
    keys = (set(plus) | set(other)) - {"trainer.logger.init_args.name"}
    diff = {k: (plus.get(k), other.get(k)) for k in keys if plus.get(k) != other.get(k)}
    assert diff == differs


def test_gitsr_plus_uses_the_gitsr_encoders():
    """GITSR+ changes the learner, not the scene representation: its branches are gitsr.yaml's."""
    import yaml

    def branches(name):
        return yaml.safe_load((recipes.FOLDER / f"{name}.yaml").read_text())["model"]["q_network"]["init_args"]["branches"]

    assert branches("gitsr_plus") == branches("gitsr")
