"""What an experiment or report refuses, in one line and before anything trains, Ray starts or a file is written;
the env the references share with the trials; one writer per experiment folder. No training here."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gitsr.cli import main
from gitsr.evaluation import METRICS
from gitsr.experiments import ExperimentConfig, Trial, grid
from gitsr.experiments.storage import StorageSpec

OFFRAMP, MERGE = "gitsr/HighwayOffRamp-v0", "gitsr/HighwayMerge-v0"


def experiment_file(tmp_path: Path, **changes) -> Path:
    """A one-trial experiment (madqn, seed 0, the keep reference) under ``tmp_path/runs/x``."""
    data = {"name": "x", "recipes": ["madqn"], "seeds": [0], "root": str(tmp_path / "runs"),
            "overrides": {"trainer.max_epochs": 1}, "eval_episodes": 1, "references": ["keep"]}
    data.update(changes)
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def refused(capsys, *args: str) -> str:
    """``gitsr <args>``'s one-line error (exit 2)."""
    with pytest.raises(SystemExit) as exit:
        main(list(args))
    err = capsys.readouterr().err
    assert exit.value.code == 2 and err.count("\n") == 1, err
    return err


# --- 1. the references run on the trials' env -------------------------------------------------------------


def test_the_evaluation_env_of_every_form_of_override():
    def env(overrides, eval_env_kwargs=None):
        cfg = ExperimentConfig(name="x", recipes=["madqn"], overrides=overrides, eval_env_kwargs=eval_env_kwargs or {})
        return grid.evaluation_env(cfg)

    assert env({}) == (None, {})
    assert env({"data.env_kwargs.n_hdvs": 2}) == (None, {"n_hdvs": 2})
    assert env({"data.env_kwargs": {"n_lanes": 4}, "data.env_kwargs.n_hdvs": 2}) == (None, {"n_lanes": 4, "n_hdvs": 2})
    assert env({"data.env_kwargs.n_hdvs": 2, "data.env_kwargs": "{n_lanes: 4}"}) == (None, {"n_lanes": 4})  # replaced
    assert env({"data.env_id": MERGE, "data.env_kwargs.n_hdvs": 2}, {"w_speed": 1.0}) == (MERGE, {"n_hdvs": 2,
                                                                                               "w_speed": 1.0})


def test_the_references_env_is_the_trials_without_what_only_a_learned_policy_reads():
    def env(overrides):
        cfg = ExperimentConfig(name="x", recipes=["driver"], overrides=overrides, eval_env_kwargs={"w_success": 0.0})
        return grid.evaluation_env(cfg), grid.evaluation_env(cfg, reference=True)

    trials, references = env({"data.env_kwargs.route_mask": True, "data.env_kwargs.shield_hdv_cut_in": "ahead",
                              "data.env_kwargs.n_hdvs": 6})
    assert trials == (None, {"route_mask": True, "shield_hdv_cut_in": "ahead", "n_hdvs": 6, "w_success": 0.0})
    # the route mask is the learned policy's input; rule 2c is the shield's, which these overrides leave off
    assert references == (None, {"n_hdvs": 6, "w_success": 0.0})
    _, references = env({"data.env_kwargs": {"cav_safety": "shield", "shield_hdv_cut_in": "ahead", "action_mask": True}})
    assert references == (None, {"cav_safety": "shield", "shield_hdv_cut_in": "ahead", "w_success": 0.0})


def test_trials_and_references_are_evaluated_on_one_env(tmp_path, monkeypatch):
    """Both evaluations get the same --env and --env-kwargs; the trial's fit gets null as null."""
    cfg = ExperimentConfig.from_yaml(experiment_file(
        tmp_path, overrides={"trainer.max_epochs": 1, "data.env_id": MERGE, "data.env_kwargs.n_hdvs": 2,
                             "model.tau": None}, eval_env_kwargs={"w_speed": 1.0}))
    calls = []

    def fake_run(args, **kwargs):  # no training, no SUMO: what each subprocess was asked to do
        calls.append(list(args))
        Path(args[args.index("--output") + 1]).write_text("{}")
        return subprocess.CompletedProcess(args, 0, "", "")

    def fake_fit(self, args, env):  # gitsr fit, which run_trial watches while it runs
        calls.append(list(args))
        dirpath = next(a.split("=", 1)[1] for a in args if a.startswith("--trainer.callbacks.dirpath="))
        Path(dirpath).mkdir(parents=True)
        (Path(dirpath) / "last.ckpt").write_bytes(b"")
        return 0

    monkeypatch.setattr(grid.subprocess, "run", fake_run)
    monkeypatch.setattr(grid._Attempt, "run", fake_fit)
    spec = StorageSpec.for_driver(cfg.location)
    trial = Trial("madqn", 0)
    grid.run_trial(cfg, trial, spec, cfg.recipe_path("madqn").read_text(), grid.trial_fingerprint(cfg, trial))
    grid.run_reference(cfg, "keep", spec)
    fit, trial_eval, reference_eval = calls
    assert "--model.tau=null" in fit and "--data.env_kwargs.n_hdvs=2" in fit  # null, not the string "None"
    env = ["--env", MERGE, "--env-kwargs", json.dumps({"n_hdvs": 2, "w_speed": 1.0})]
    for call in (trial_eval, reference_eval):
        start = call.index("--env")
        assert call[start:start + 4] == env, call


def test_a_reference_runs_with_the_dotted_env_overrides(tmp_path):
    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, overrides={"data.env_kwargs.n_hdvs": 2}))
    grid.run_reference(cfg, "keep", StorageSpec.for_driver(cfg.location))  # one real episode
    ran = json.loads((cfg.folder / "reference" / "keep.json").read_text())
    assert ran["env_kwargs"] == {"n_hdvs": 2} and ran["episodes"] == 1


@pytest.mark.parametrize("overrides, match", [
    ({"data.env_kwargs.n_hdvs": 2}, r"reference/keep \(evaluated with env arguments \{\}\)"),
    ({"data.env_id": MERGE}, rf"reference/keep \(evaluated on {OFFRAMP}\)"),
])
def test_a_reference_of_another_env_is_refused_not_kept(overrides, match, tmp_path):
    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, overrides=overrides))
    trial = cfg.folder / "trials" / "madqn-seed0"
    trial.mkdir(parents=True)
    (trial / "done.json").write_text(json.dumps({"config": grid.trial_fingerprint(cfg, Trial("madqn", 0))}))
    (cfg.folder / "reference").mkdir()
    (cfg.folder / "reference" / "keep.json").write_text(json.dumps(
        {"episodes": 1, "seed": 0, "env_id": OFFRAMP, "env_kwargs": {}}))  # run with the default env
    with pytest.raises(ValueError, match=match):
        grid.run_experiment(cfg)


# --- 5. one writer per experiment folder ------------------------------------------------------------------


def test_two_lock_attempts_on_one_folder(tmp_path):
    with grid.experiment_lock(tmp_path / "e"):
        with pytest.raises(RuntimeError, match=f"{tmp_path / 'e'} is being written by another gitsr experiment "
                                               rf"\(PID {os.getpid()}\)"):
            with grid.experiment_lock(tmp_path / "e"):
                pass
    with grid.experiment_lock(tmp_path / "e"):  # released
        pass


def test_a_second_run_of_one_experiment_is_refused_at_once(tmp_path, capsys):
    path = experiment_file(tmp_path)
    folder = tmp_path / "runs" / "x"
    log = folder / "trials" / "madqn-seed0" / "fit.log"  # the first run's trial, mid-training
    log.parent.mkdir(parents=True)
    log.write_text("training")
    code = ("import sys, time\nfrom pathlib import Path\nfrom gitsr.experiments.grid import experiment_lock\n"
            "with experiment_lock(Path(sys.argv[1])):\n    print('locked', flush=True)\n    time.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        err = refused(capsys, "experiment", "--config", str(path))
        assert holder.poll() is None  # refused while the holder still holds it: it did not wait for the lock
        assert str(folder) in err and f"PID {holder.pid}" in err
        assert log.read_text() == "training" and not (folder / "experiment.yaml").exists()  # nothing touched
    finally:
        holder.kill()  # SIGKILL: no clean-up in the holder
        holder.wait()
    with grid.experiment_lock(folder):  # the kernel released the killed holder's lock
        assert (folder / ".lock").read_text().strip() == str(os.getpid())


# --- 6. the folder name ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["..", ".", "../elsewhere", "a/b", "/tmp/elsewhere", ""])
def test_a_name_that_is_not_one_plain_folder_is_refused(name, tmp_path):
    with pytest.raises(ValueError, match=r"name must be one plain folder name .*, got"):
        ExperimentConfig.from_yaml(experiment_file(tmp_path, name=name))
    cfg = ExperimentConfig(name=name, recipes=["madqn"], root=str(tmp_path / "runs"))  # built in Python
    with pytest.raises(ValueError, match="name must be one plain folder name"):
        grid.run_experiment(cfg)
    assert not (tmp_path / "runs").exists()


# --- 7. trial arguments checked up front -----------------------------------------------------------------


@pytest.mark.parametrize("changes, named", [
    ({"overrides": {"model.tau": "fast"}}, "trial madqn-seed0: override model.tau='fast': "),
    # not optional: refused by the learner's constructor, built once before Ray starts
    ({"overrides": {"model.gamma": None}}, "trial madqn-seed0: model: gamma must be a number, got None"),
    ({"overrides": {"trainer.max_epochs": 1, "model.nope": 1}},
     "trial madqn-seed0: override model.nope=1: Parser key \"model\": gitsr.rl.MADQN: Option 'nope' is not accepted"),
    ({"overrides": {"data.env_kwargs.n_hdv": 2}}, "trial madqn-seed0: data.env_id / data.env_kwargs: "
                                                  f"{OFFRAMP} (HighwayOffRampEnv) takes no argument 'n_hdv'"),
    ({"eval_env_kwargs": {"w_sucess": 0.0}}, "trial madqn-seed0: eval_env_kwargs: "
                                             f"{OFFRAMP} (HighwayOffRampEnv) takes no argument 'w_sucess'"),
    ({"overrides": {"data.env_id": "gitsr/Nope-v0"}}, "unknown env id 'gitsr/Nope-v0'"),
    # a value, and a relation between values: the task's configuration is built, with no SUMO
    ({"overrides": {"data.env_kwargs.n_hdvs": -1}}, "trial madqn-seed0: data.env_id / data.env_kwargs: n_hdvs"),
    ({"overrides": {"data.env_kwargs.route_mask": True}},
     "trial madqn-seed0: data.env_id / data.env_kwargs: route_mask=True masks lane changes"),
    ({"eval_env_kwargs": {"shield_hdv_cut_in": "ahead"}}, "trial madqn-seed0: eval_env_kwargs: shield_hdv_cut_in="),
])
def test_bad_trial_arguments_are_refused_before_ray_starts(changes, named, tmp_path, capsys):
    import ray

    err = refused(capsys, "experiment", "--config", str(experiment_file(tmp_path, **changes)))
    assert named in err
    assert not ray.is_initialized() and not (tmp_path / "runs" / "x").exists()  # no folder holding only a lock


def test_a_null_override_that_the_trial_takes_passes_the_check(tmp_path):
    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, overrides={"model.tau": None}))
    grid.check_trials(cfg, [Trial("madqn", 0)])  # MADQN's tau: float | None; None is no soft update
    from gitsr.cli import resolve_recipe_args

    config = grid.fit_parser().parse_args(resolve_recipe_args(["--config", "madqn",
                                                               *grid._override_args(cfg.overrides)]))
    assert config.model.class_path == "gitsr.rl.MADQN" and config.model.init_args.tau is None


# --- 8. one-line errors ----------------------------------------------------------------------------------


def test_a_failed_trial_keeps_the_head_and_the_tail_of_its_error():
    from ray.exceptions import RayTaskError

    text = ("trial madqn-seed0: gitsr fit exited with 1:\n" + "".join(f"log line {i}\n" for i in range(1000))
            + "ValueError: the last line")
    wrapped = RayTaskError("run_trial", "Traceback (most recent call last):\n  ...", RuntimeError(text))
    for exc in (RuntimeError(text), wrapped, wrapped.as_instanceof_cause()):  # ray.get raises the last kind
        entry = grid.failure(exc)
        assert entry["status"] == "failed"
        error = entry["error"]
        assert error.startswith("trial madqn-seed0: gitsr fit exited with 1:\nlog line 0\n")
        assert error.endswith("log line 999\nValueError: the last line") and "characters left out" in error
        assert len(error) < 2100


def test_an_unreachable_ray_address_fails_fast_in_one_line(tmp_path, capsys):
    import ray

    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    start = time.time()
    err = refused(capsys, "experiment", "--config", str(experiment_file(tmp_path)), "--address", f"127.0.0.1:{port}")
    assert time.time() - start < 30 and f"no Ray cluster at 127.0.0.1:{port}" in err
    assert not ray.is_initialized()


def fake_trial(folder: Path, recipe: str = "madqn", env_id: str = OFFRAMP, env_kwargs: dict | None = None) -> Path:
    """A finished trial as the report reads it: done.json, eval.json, csv/version_0/metrics.csv."""
    trial = folder / "trials" / f"{recipe}-seed0"
    (trial / "csv" / "version_0").mkdir(parents=True)
    (trial / "done.json").write_text(json.dumps({"trial": trial.name, "recipe": recipe, "seed": 0}))
    per = [{"success_rate": 0.5, "collisions": 1.0, "mean_speed": 10.0, "return": 100.0 + k} for k in range(3)]
    (trial / "eval.json").write_text(json.dumps(
        {"policy": "checkpoint:last.ckpt", "env_id": env_id, "env_kwargs": env_kwargs or {}, "episodes": 3, "seed": 0,
         "metrics": {m: {"mean": float(np.mean([e[m] for e in per])), "std": 0.0} for m in METRICS},
         "per_episode": per}))
    rows = ["epoch,episode/return,episode/success_rate,episode/collisions,episode/mean_speed"]
    rows += [f"{k},{10.0 * k},0.5,1.0,9.0" for k in range(4)]
    (trial / "csv" / "version_0" / "metrics.csv").write_text("\n".join(rows) + "\n")
    return trial


def fake_experiment(root: Path, name: str, **trial) -> Path:
    folder = root / name
    fake_trial(folder, **trial)
    (folder / "experiment.yaml").write_text(yaml.safe_dump(
        {"name": name, "eval_episodes": 3, "eval_seed": 0, "eval_env_kwargs": {}}))
    return folder


def test_a_report_output_that_is_a_file_is_refused(tmp_path, capsys):
    folder = fake_experiment(tmp_path, "a")
    (tmp_path / "out.md").write_text("mine")
    err = refused(capsys, "report", str(folder), "--output", str(tmp_path / "out.md"))
    assert f"the output {tmp_path / 'out.md'} is a file" in err
    assert (tmp_path / "out.md").read_text() == "mine"


NOT_AN_EVALUATION = "not a result of gitsr evaluate (no numbers metrics.success_rate.mean and .std)"


@pytest.mark.parametrize("name, content, why", [
    ("trials/madqn-seed0/eval.json", "{not json", "not valid JSON"),
    ("trials/madqn-seed0/eval.json", '{"metrics": {}}', NOT_AN_EVALUATION),
    ("trials/madqn-seed0/eval.json", '[1, 2]', NOT_AN_EVALUATION),
    ("trials/madqn-seed0/done.json", "", "not valid JSON"),
    ("experiment.yaml", "name: [x\n", "not valid YAML at line"),
    ("experiment.yaml", "- a\n- list\n", "an experiment is a mapping of keys, not list"),
    ("trials/madqn-seed0/validation.jsonl", '{"episode": 100}\n{"val/success_rate"',
     'line 2 is no validation record {"episode": ..., ...}'),
])
def test_a_damaged_file_in_the_folder_is_named(name, content, why, tmp_path, capsys):
    folder = fake_experiment(tmp_path, "a")
    (folder / name).write_text(content)
    err = refused(capsys, "report", str(folder), "--output", str(tmp_path / "out"))
    assert f"{folder / name} is damaged: {why}" in err
    assert not (tmp_path / "out").exists()  # nothing written


def test_an_unknown_compared_method_is_named_with_the_known_ones(tmp_path, capsys):
    folder = fake_experiment(tmp_path, "a")
    err = refused(capsys, "report", str(folder), "--output", str(tmp_path / "out"), "--compare", "madqn:nope")
    assert "compare madqn:nope: no method 'nope'" in err and "the methods are ['madqn']" in err


@pytest.mark.parametrize("theirs, difference", [
    ({"env_id": MERGE}, f"env_id {MERGE} vs {OFFRAMP}"),
    ({"env_kwargs": {"n_hdvs": 2}}, "n_hdvs 2 vs '(default)'"),
])
def test_report_with_a_folder_of_another_task_is_refused(theirs, difference, tmp_path, capsys):
    folder = fake_experiment(tmp_path, "offramp")
    other = fake_experiment(tmp_path, "other", recipe="gitsr", **theirs)
    err = refused(capsys, "report", str(folder), "--with", str(other), "--output", str(tmp_path / "out"))
    assert f"{other} was evaluated on another task than {folder}: {difference}" in err


def test_report_with_a_folder_that_differs_only_in_what_the_policy_observes(tmp_path):
    from gitsr.experiments.report import write_report

    folder = fake_experiment(tmp_path, "full", env_kwargs={"action_mask": True, "route_mask": True,
                                                           "shield_hdv_cut_in": "ahead", "follower_gap": "idm",
                                                           "w_success": 0.0})
    other = fake_experiment(tmp_path, "ablation", recipe="gitsr", env_kwargs={"w_success": 0.0})  # no masks
    result = write_report(folder, tmp_path / "out", also=[other])
    assert result["methods"] == ["gitsr", "madqn"]


# --- 9. recipes composed on a base -----------------------------------------------------------------------

BRANCHES = "model.q_network.init_args.branches"


def test_a_composed_recipe_is_the_base_with_only_the_taken_keys_of_the_recipe(tmp_path):
    from gitsr import recipes

    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, base="driver", take=[BRANCHES],
                                                     recipes=["gitsr", "gitsr_scenecentric"]))
    driver = yaml.safe_load(Path(recipes.resolve("driver")).read_text())
    for name in ("gitsr", "gitsr_scenecentric"):  # branches other than the driver's own (MADQN's)
        composed = yaml.safe_load(cfg.recipe_text(name))
        own = yaml.safe_load(Path(recipes.resolve(name)).read_text())
        assert composed["model"]["q_network"]["init_args"]["branches"] == own["model"]["q_network"]["init_args"][
            "branches"] != driver["model"]["q_network"]["init_args"]["branches"]
        # everything else is the base's: the dueling head (the recipe's head_hidden is not taken), the learner
        # and the data, the training length
        composed["model"]["q_network"]["init_args"]["branches"] = driver["model"]["q_network"]["init_args"]["branches"]
        assert composed == driver
    assert cfg.recipe_text("gitsr").startswith("# composed by experiment x: ")
    plain = ExperimentConfig.from_yaml(experiment_file(tmp_path))
    assert plain.recipe_text("madqn") == Path(recipes.resolve("madqn")).read_text()  # no base: the file as it is


def test_a_composed_trial_is_checked_as_it_will_run_and_its_fingerprint_names_the_base(tmp_path):
    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, base="driver", take=[BRANCHES],
                                                     recipes=["madqn_transformer"]))
    grid.check_trials(cfg, [Trial("madqn_transformer", 0)])  # gitsr fit's parser, the learner built once
    composed = grid.trial_fingerprint(cfg, Trial("madqn_transformer", 0))
    plain = grid.trial_fingerprint(ExperimentConfig.from_yaml(experiment_file(
        tmp_path, recipes=["madqn_transformer"])), Trial("madqn_transformer", 0))
    assert composed["base"].endswith("driver.yaml") and composed["take"] == [BRANCHES]
    assert composed["recipe_sha256"] != plain["recipe_sha256"] and "base" not in plain
    # a base whose composed recipe gitsr fit refuses is refused here, naming the trial
    bad = tmp_path / "bad_base.yaml"
    bad.write_text(Path(grid.RECIPES_DIR / "driver.yaml").read_text().replace("gamma: 0.98", "gamma: fast"))
    cfg = ExperimentConfig.from_yaml(experiment_file(tmp_path, base=str(bad), take=[BRANCHES],
                                                     recipes=["madqn_transformer"]))
    with pytest.raises(ValueError, match="trial madqn_transformer-seed0: recipe madqn_transformer: .*gamma"):
        grid.check_trials(cfg, [Trial("madqn_transformer", 0)])


@pytest.mark.parametrize("changes, named", [
    ({"base": "driver"}, "base and take go together"),
    ({"take": [BRANCHES]}, "base and take go together"),
    ({"base": "driver", "take": ["model.q_network.init_args.brnaches"]},
     "recipe 'madqn' (" + str(grid.RECIPES_DIR / "madqn.yaml") + ") has no model.q_network.init_args.brnaches (no "
     "model.q_network.init_args.brnaches; there: ['branches', 'head_hidden', 'n_actions'])"),
    ({"base": "driver", "take": ["model.q_network.init_args.head_hidden"]},
     "base 'driver' (" + str(grid.RECIPES_DIR / "driver.yaml") + ") has no model.q_network.init_args.head_hidden"),
    ({"base": "nope", "take": [BRANCHES]}, "no recipe 'nope'"),
    ({"base": "driver", "take": ["model..q_network"]}, "take must be a list of dotted keys"),
])
def test_a_composition_that_cannot_be_made_is_refused_naming_the_key(changes, named, tmp_path, capsys):
    err = refused(capsys, "experiment", "--config", str(experiment_file(tmp_path, **changes)))
    assert named in err, err
