"""Real short fits on SUMO through the gitsr command, each in its own process (libsumo: one per process)."""

import csv
import json
import os
from pathlib import Path

import pytest
import torch

from tests import cli

RECIPE = str(Path(__file__).parents[1] / "recipes" / "quick.yaml")
SMALL = ["--data.warmup_steps=64", "--data.buffer_size=4000", "--data.epsilon_decay_steps=200",
         "--trainer.enable_progress_bar=false", "--trainer.log_every_n_steps=1"]


def gitsr(*args, cwd=None, env=None):
    return cli.gitsr(*args, cwd=cwd, env=env)


def fit(out: Path, *extra, episodes=2):
    out.mkdir(parents=True, exist_ok=True)
    proc = gitsr("fit", "--config", RECIPE, f"--trainer.max_epochs={episodes}", *SMALL,
                 "--trainer.logger=lightning.pytorch.loggers.CSVLogger", f"--trainer.logger.save_dir={out}", *extra,
                 cwd=out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (metrics_file,) = out.rglob("metrics.csv")  # <save_dir>/<logger name>/version_0
    return metrics_file.parent


def metrics(run: Path) -> list[dict]:
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def column(rows, name):
    return [float(r[name]) for r in rows if r.get(name)]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    return fit(tmp_path_factory.mktemp("first"))


def test_fit_logs_every_episode_and_writes_a_checkpoint(first_run):
    rows = metrics(first_run)
    for name in ("episode/return", "episode/success_rate", "episode/collisions", "episode/mean_speed",
                 "episode/epsilon", "episode/env_steps_per_s"):
        assert len(column(rows, name)) == 2, name
    assert len(column(rows, "train/loss")) > 10
    assert (first_run / "checkpoints" / "last.ckpt").is_file()
    assert (first_run / "config.yaml").is_file()


def test_evaluate_loads_the_checkpoint(first_run):
    ckpt = first_run / "checkpoints" / "last.ckpt"
    proc = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "2", "--seed", "0")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    assert result["policy"] == f"checkpoint:{ckpt}" and result["episodes"] == 2
    assert set(result["metrics"]) == {"success_rate", "collisions", "mean_speed", "return"}
    bad = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "2", "--seed", str(2**30))
    assert bad.returncode == 2 and "2**30" in bad.stderr


def test_a_checkpoints_q_values_are_what_its_greedy_policy_takes_and_the_margin_is_kept(first_run, tmp_path):
    import numpy as np

    from gitsr.envs import make
    from gitsr.evaluation import GreedyPolicy, resolve_policy
    from gitsr.rl.checkpoint import load_module

    ckpt = first_run / "checkpoints" / "last.ckpt"
    module, data = load_module(str(ckpt))
    env = make(data.get("env_id"), **(data.get("env_kwargs") or {}))
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            q = module.q_values(obs)
            assert q.shape == (env.unwrapped.n_cavs, 9) and np.isfinite(q).all()  # quick.yaml masks no action
            greedy = GreedyPolicy(module)(obs)
            assert greedy.tolist() == q.argmax(-1).tolist()
            obs, *_ = env.step(greedy)
        # the margin reaches the policy an evaluation runs
        resolved = resolve_policy(checkpoint=str(ckpt), speed_margin=0.05)
        assert resolved.make_policy(env.unwrapped.n_cavs, 0).speed_margin == 0.05
        assert resolve_policy(checkpoint=str(ckpt)).make_policy(env.unwrapped.n_cavs, 0).speed_margin == 0.0
    finally:
        env.close()
    proc = gitsr("evaluate", "--checkpoint", str(ckpt), "--episodes", "1", "--seed", "0", "--speed-margin", "0.05")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["speed_margin"] == 0.05
    gif = tmp_path / "margin.gif"
    proc = gitsr("render", "--checkpoint", str(ckpt), "--seed", "0", "--speed-margin", "0.05", "--output", str(gif))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["speed_margin"] == 0.05 and gif.stat().st_size > 0
    bad = gitsr("evaluate", "--policy", "sumo", "--episodes", "1", "--speed-margin", "0.05")
    assert bad.returncode != 0 and "the reference policy 'sumo' has none" in bad.stderr


def test_same_seed_gives_the_same_losses(first_run, tmp_path):
    again = fit(tmp_path)
    assert column(metrics(again), "train/loss") == column(metrics(first_run), "train/loss")
    other = fit(tmp_path / "other", "--seed_everything=1", "--data.seed=1")
    assert column(metrics(other), "train/loss") != column(metrics(first_run), "train/loss")


def test_resume_continues_the_step_count_and_epsilon(first_run, tmp_path):
    ckpt = first_run / "checkpoints" / "last.ckpt"
    state = torch.load(ckpt, weights_only=True)
    steps_before, global_before = state["ReplayDataModule"]["env_steps"], state["global_step"]
    eps_before = column(metrics(first_run), "episode/epsilon")[-1]
    resumed = fit(tmp_path, f"--ckpt_path={ckpt}", episodes=4)
    rows = metrics(resumed)
    env_steps, eps = column(rows, "episode/env_steps"), column(rows, "episode/epsilon")
    assert len(env_steps) == 2  # episodes 3 and 4 only
    assert env_steps[0] > steps_before and eps[0] < eps_before
    assert [int(float(r["epoch"])) for r in rows if r.get("episode/env_steps")] == [2, 3]
    after = torch.load(resumed / "checkpoints" / "last.ckpt", weights_only=True)
    assert after["global_step"] > global_before and after["ReplayDataModule"]["episodes"] == 4


def test_wandb_offline_runs_share_a_folder(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}  # the recipe's own offline logger
    for _ in range(2):
        proc = gitsr("fit", "--config", RECIPE, "--trainer.max_epochs=1", *SMALL, cwd=tmp_path, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted((tmp_path / "runs" / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(list(r.glob("run-*.wandb")) for r in runs)
    configs = sorted((tmp_path / "runs" / "gitsr").glob("*/config.yaml"))
    assert len(configs) == 2  # each run keeps its own config next to its checkpoints


def test_bad_config_is_named(tmp_path):
    proc = gitsr("fit", "--config", RECIPE, "--model.q_network.init_args.branches.0.init_args.encoder.class_path="
                 "gitsr.encoders.NoSuchEncoder", "--trainer.logger=false", cwd=tmp_path)
    assert proc.returncode != 0 and "NoSuchEncoder" in proc.stderr
    proc = gitsr("fit", "--config", RECIPE, "--model.gama=0.5", "--trainer.logger=false", cwd=tmp_path)
    assert proc.returncode != 0 and "gama" in proc.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(RECIPE).read_text().replace("init_args: {embed_dim", "init_args: {in_dim: 150, embed_dim"))
    proc = gitsr("fit", "--config", str(bad), "--trainer.max_epochs=1", *SMALL, "--trainer.logger=false", cwd=tmp_path)
    assert proc.returncode != 0 and "in_dim: 153" in proc.stderr


@pytest.mark.parametrize("arg, message", [
    ("--data.batch_size=0", "batch_size must be at least 1, got 0"),
    ("--model.gamma=1.5", "gamma must be in [0, 1], got 1.5"),
    ("--model.gamma=null", "gamma must be a number, got None"),  # the learner refuses it: one line too
    ("--data.env_kwargs.n_cavs=0", "n_cavs must be an integer >= 1, got 0"),
    ("--data.env_kwargs.hdv_depart_speed=-5", "hdv_depart_speed must be a finite number >= 0, got -5"),
    ("--data.env_kwargs.exits=[]", "exits must give at least one off-ramp position"),
    ("--data.env_kwargs.n_hdvs=6", "set in_dim: 110 in the recipe"),  # a width given in the recipe must fit
    ("--data.buffer_size=10", "buffer_size (10) must hold at least one batch"),
    ("--data.env_kwargs.w_route=5", "route_gamma (0.99) must be the learner's gamma (0.9)"),  # else not potential-based
])
def test_bad_fit_arguments_are_one_line_and_leave_no_run_folder(arg, message, tmp_path):
    recipe = tmp_path.parent / f"{tmp_path.name}-madqn.yaml"  # madqn with its width written out (150: 14 vehicles)
    recipe.write_text(Path(RECIPE).with_name("madqn.yaml").read_text().replace("{hidden_dims", "{in_dim: 150, hidden_dims"))
    env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}  # the recipe's own offline W&B logger
    proc = gitsr("fit", "--config", str(recipe), "--trainer.max_epochs=1", arg, cwd=tmp_path, env=env)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "gitsr fit: error: " in proc.stderr and message in proc.stderr and "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []  # no runs/, no version_N/, no offline W&B run


def test_project_checkpoints_load_without_unpickling_code(first_run):
    from gitsr.rl.checkpoint import load_module

    module, data = load_module(first_run / "checkpoints" / "last.ckpt")
    assert data["env_id"] == "gitsr/HighwayOffRamp-v0" and module.obs_keys


def test_num_envs_runs_are_reproducible_and_keep_the_update_ratio(tmp_path):
    a = fit(tmp_path / "a", "--data.num_envs=2", episodes=4)
    b = fit(tmp_path / "b", "--data.num_envs=2", episodes=4)
    losses = column(metrics(a), "train/loss")
    assert losses and losses == column(metrics(b), "train/loss")
    rows = metrics(a)
    assert len(column(rows, "episode/return")) == 4  # one logged episode per epoch, as with one env
    state = torch.load(a / "checkpoints" / "last.ckpt", weights_only=True)
    env_steps, every = state["ReplayDataModule"]["env_steps"], 2  # quick.yaml: train_every 2
    assert state["global_step"] == env_steps // every  # one update per train_every transitions of any env
    assert state["ReplayDataModule"]["episodes"] == 4
