"""A real (tiny) experiment grid on a local Ray, its re-run, a failing trial, and its report."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from gitsr.experiments import ExperimentConfig

RECIPES = Path(__file__).parents[2] / "recipes"

# one xdist worker runs them all (make test: --dist loadgroup): the module's grid fixture is shared, and no two
# Ray clusters of these tests start at once
pytestmark = pytest.mark.xdist_group("ray")


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def gitsr(*args):
    return subprocess.run([sys.executable, "-m", "gitsr.cli", *args], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """experiments/smoke.yaml in a temporary root, plus a recipe that cannot run."""
    tmp = tmp_path_factory.mktemp("exp")
    broken = tmp / "broken.yaml"
    broken.write_text((RECIPES / "madqn.yaml").read_text().replace("{hidden_dims", "{in_dim: 7, hidden_dims"))
    smoke = yaml.safe_load((RECIPES.parent / "experiments" / "smoke.yaml").read_text())
    smoke.update(root=str(tmp / "runs"), recipes=smoke["recipes"] + [str(broken)],
                 validation={"every_n_episodes": 2, "episodes": 1, "seed": 5000, "save_best": False})
    cfg = write(tmp / "smoke.yaml", smoke)
    # an attempt at gitsr-seed0 that was interrupted: a stale checkpoint, no done.json
    stale = tmp / "runs" / "smoke" / "trials" / "gitsr-seed0" / "checkpoints"
    stale.mkdir(parents=True)
    torch.save({"epoch": 99, "state_dict": {}}, stale / "last.ckpt")
    # and a resume checkpoint of madqn-seed0 run with other settings: not resumed from
    other = tmp / "runs" / "smoke" / "trials" / "madqn-seed0" / "resume"
    other.mkdir(parents=True)
    torch.save({"epoch": 1, "state_dict": {}}, other / "last.ckpt")
    (other / "meta.json").write_text(json.dumps({"config": {"seed": 0, "overrides": {"trainer.max_epochs": 50}}}))
    first = gitsr("experiment", "--config", str(cfg))
    second = gitsr("experiment", "--config", str(cfg))
    return tmp / "runs" / "smoke", first, second, cfg


def test_a_failing_trial_is_reported_and_the_others_finish(experiment):
    folder, first, *_ = experiment
    assert first.returncode == 1  # some trial failed
    summary = json.loads((folder / "summary.json").read_text())
    # the second run rewrote the summary; the first run's statuses are in its stdout
    lines = first.stdout.splitlines()  # Ray's own messages come first; the summary is the last JSON
    start = max(i for i, line in enumerate(lines) if line == "{")
    statuses = json.loads("\n".join(lines[start:]))["trials"]
    assert statuses["madqn-seed0"]["status"] == statuses["gitsr-seed0"]["status"] == "finished"
    assert statuses["broken-seed0"]["status"] == "failed" and "in_dim: 150" in statuses["broken-seed0"]["error"]
    # the error as the trial raised it, its head kept (not Ray's wrapper, not only the log's tail)
    assert statuses["broken-seed0"]["error"].startswith("trial broken-seed0: gitsr fit exited with")
    assert all(statuses[f"reference/{p}"]["status"] == "finished" for p in ("random", "sumo", "keep"))
    trial = folder / "trials" / "madqn-seed0"
    for name in ("done.json", "eval.json", "checkpoints/last.ckpt", "csv/version_0/metrics.csv", "fit.log"):
        assert (trial / name).is_file(), name
    done = json.loads((trial / "done.json").read_text())
    # trained from scratch (the resume checkpoint there was another configuration's), on this machine's folder
    assert done["resumed_from_episode"] is None and done["storage"] == "direct" and done["gpus"] == ""
    assert not (trial / "resume").exists()
    assert summary["experiment"] == "smoke"


def test_the_validation_during_training_lands_in_each_trial(experiment):
    folder, *_ = experiment
    for name in ("madqn-seed0", "gitsr-seed0"):
        lines = (folder / "trials" / name / "validation.jsonl").read_text().splitlines()
        records = [json.loads(line) for line in lines]
        # every 2 of the 3 training episodes, and after the last
        assert [r["episode"] for r in records] == [2, 3], name
        assert all(0.0 <= r["val/success_rate"] <= 1.0 and r["val/mean_speed"] > 0 for r in records), records
        assert not (folder / "trials" / name / "checkpoints" / "best.ckpt").exists()  # save_best: false
    done = json.loads((folder / "trials" / "madqn-seed0" / "done.json").read_text())
    assert done["config"]["validation"]["every_n_episodes"] == 2  # a changed validation is another trial


def test_rerun_skips_finished_trials_and_retries_failed_ones(experiment):
    folder, _, second, _ = experiment
    statuses = json.loads((folder / "summary.json").read_text())["trials"]
    assert statuses["madqn-seed0"]["status"] == statuses["gitsr-seed0"]["status"] == "skipped (finished before)"
    assert statuses["broken-seed0"]["status"] == "failed"  # tried again, still broken
    assert "reference/random" not in statuses  # its result was kept


def test_report_writes_the_table_and_figures(experiment, tmp_path):
    folder, *_ = experiment
    proc = gitsr("report", str(folder), "--output", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = (tmp_path / "results.md").read_text()
    assert "| gitsr | 1 |" in table and "| madqn | 1 |" in table
    assert "random (reference)" in table and "sumo (reference)" in table and "keep (reference)" in table
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert rows[0].startswith("method,seeds,success rate") and len(rows) == 6  # 2 methods, 3 references
    for fig in ("fig6_training.png", "fig7_speed.png", "fig3_grid.png"):
        assert (tmp_path / fig).stat().st_size > 5000, fig


def test_report_joins_another_folder_evaluated_on_the_same_episodes(experiment, tmp_path):
    folder, *_ = experiment
    other = tmp_path / "ablation"
    (other / "trials").mkdir(parents=True)
    shutil.copy(folder / "experiment.yaml", other / "experiment.yaml")
    trial = other / "trials" / "gitsr_minus-seed0"
    shutil.copytree(folder / "trials" / "gitsr-seed0", trial)
    done = json.loads((trial / "done.json").read_text())
    (trial / "done.json").write_text(json.dumps(dict(done, recipe="gitsr_minus")))
    proc = gitsr("report", str(folder), "--with", str(other), "--output", str(tmp_path / "out"),
                 "--compare", "gitsr:gitsr_minus")
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| gitsr | 1 |" in table and "| gitsr_minus | 1 |" in table and "gitsr vs gitsr_minus" in table
    exp = yaml.safe_load((other / "experiment.yaml").read_text())
    write(other / "experiment.yaml", dict(exp, eval_seed=exp["eval_seed"] + 1))
    proc = gitsr("report", str(folder), "--with", str(other), "--output", str(tmp_path / "out2"))
    assert proc.returncode != 0 and "evaluated on other episodes" in proc.stderr


def test_an_interrupted_trial_is_retrained_and_evaluates_its_own_model(experiment):
    folder, *_ = experiment
    checkpoints = folder / "trials" / "gitsr-seed0" / "checkpoints"
    assert not list(checkpoints.glob("last-v*.ckpt"))  # no second last.ckpt beside the stale one
    last = torch.load(checkpoints / "last.ckpt", weights_only=True)
    assert last["epoch"] != 99 and last["state_dict"]  # the stale file was replaced by this attempt's
    assert not list(checkpoints.parent.rglob("*.part"))
    done = json.loads((folder / "trials" / "gitsr-seed0" / "done.json").read_text())
    assert done["config"]["seed"] == 0 and done["config"]["overrides"]["trainer.max_epochs"] == 3


def test_changed_settings_are_refused_not_skipped(experiment):
    folder, _, _, cfg = experiment
    before = (folder / "experiment.yaml").read_text()
    data = yaml.safe_load(cfg.read_text())
    data["overrides"]["trainer.max_epochs"] = 5
    changed = write(cfg.with_name("changed.yaml"), data)
    proc = gitsr("experiment", "--config", str(changed))
    assert proc.returncode == 2 and "holds results of another configuration" in proc.stderr
    assert "gitsr-seed0" in proc.stderr and "'trainer.max_epochs': 3" in proc.stderr
    assert (folder / "experiment.yaml").read_text() == before  # it claims nothing new
    data = yaml.safe_load(cfg.read_text())
    data["eval_episodes"] = 4  # the references too were evaluated on other episodes
    proc = gitsr("experiment", "--config", str(write(cfg.with_name("changed2.yaml"), data)))
    assert proc.returncode == 2 and "reference/random" in proc.stderr
    data = yaml.safe_load(cfg.read_text())
    data["eval_env_kwargs"] = {"w_speed": 1.0}  # scored under another reward: trials and references
    proc = gitsr("experiment", "--config", str(write(cfg.with_name("changed3.yaml"), data)))
    assert proc.returncode == 2 and "eval_env_kwargs" in proc.stderr
    assert "reference/random (evaluated with env arguments {})" in proc.stderr


def test_two_recipes_with_one_name_are_refused(tmp_path):
    other = tmp_path / "alt" / "madqn.yaml"
    other.parent.mkdir()
    other.write_text((RECIPES / "madqn.yaml").read_text())
    with pytest.raises(ValueError, match="would share the trial folders 'madqn-seed"):
        ExperimentConfig.from_yaml(write(tmp_path / "a.yaml", {"name": "x", "recipes": ["madqn", str(other)]}))


@pytest.mark.parametrize("text, match", [
    ("name: x\nrecipes: [gitsr\n", "not valid YAML at line"),
    ("- just\n- a list\n", "a mapping of keys"),
    ("name: x\nrecipes: [gitsr]\nseeds: [zero]\n", "seeds must be a list of integers, got \\['zero'\\]"),
    ("name: x\nrecipes: gitsr\n", "recipes must be a list"),
    ("name: x\nrecipes: [gitsr]\neval_episodes: 0\n", "eval_episodes must be an integer >= 1"),
    ("name: x\nrecipes: [gitsr]\noverrides: [1]\n", "overrides must be a mapping"),
    ("name: x\nrecipes: [gitsr]\nseeds: [0, 0]\n", "repeat a seed"),
    ("name: x\nrecipes: [gitsr]\ngpus_per_trial: -1\n", "gpus_per_trial must be a number >= 0"),
    ("name: x\nrecipes: [gitsr]\ngpus_per_trial: 1.5\n", "a fraction of one GPU, or whole GPUs"),
    ("name: x\nrecipes: [gitsr]\ncheckpoint_every: 0\n", "checkpoint_every must be an integer >= 1"),
    ("name: x\nrecipes: [gitsr]\nstorage: ''\n", "storage must be a URI"),
    ("name: x\nrecipes: [gitsr]\nvalidation: {log_file: a.jsonl}\n", "validation must be null or a mapping of"),
    ("name: x\nrecipes: [gitsr]\nvalidation: {episods: 2}\n", "validation: .*unexpected keyword argument 'episods'"),
    ("name: x\nrecipes: [gitsr]\nvalidation: {monitor: speed}\n", "validation: Validation monitor must be one of"),
    ("name: x\nrecipes: [gitsr]\neval_checkpoint: best\n", "eval_checkpoint 'best' needs a validation that keeps"),
    ("name: x\nrecipes: [gitsr]\neval_checkpoint: first\n", "eval_checkpoint must be 'last' or 'best'"),
])
def test_malformed_experiment_files_are_one_line_before_any_folder(text, match, tmp_path):
    path = tmp_path / "e.yaml"
    path.write_text(text.replace("name: x", f"name: x\nroot: {tmp_path / 'runs'}"))
    with pytest.raises(ValueError, match=match):
        ExperimentConfig.from_yaml(path)
    proc = gitsr("experiment", "--config", str(path))
    assert proc.returncode == 2 and str(path) in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "runs").exists()


def test_config_errors_are_named(tmp_path):
    with pytest.raises(ValueError, match="unknown keys"):
        ExperimentConfig.from_yaml(write(tmp_path / "a.yaml", {"name": "x", "recipes": ["gitsr"], "seed": [0]}))
    with pytest.raises(ValueError, match="no recipe 'nope'"):
        ExperimentConfig.from_yaml(write(tmp_path / "b.yaml", {"name": "x", "recipes": ["nope"]}))
    with pytest.raises(ValueError, match="reference"):
        ExperimentConfig.from_yaml(write(tmp_path / "c.yaml", {"name": "x", "recipes": ["gitsr"], "references": ["idm"]}))
    with pytest.raises(ValueError, match="missing"):
        ExperimentConfig.from_yaml(write(tmp_path / "d.yaml", {"recipes": ["gitsr"]}))


@pytest.mark.parametrize("name", ["smoke", "paper"])
def test_shipped_experiments_parse(name):
    cfg = ExperimentConfig.from_yaml(Path(__file__).parents[2] / "experiments" / f"{name}.yaml")
    assert cfg.references == ["random", "sumo", "keep"]
    if name == "paper":
        assert cfg.seeds == [0, 1, 2] and not cfg.overrides and len(cfg.recipes) == 7
