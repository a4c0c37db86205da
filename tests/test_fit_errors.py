"""What ``gitsr fit`` and ``gitsr evaluate`` refuse about a checkpoint, and what a failed fit leaves on disk:
one line, exit code 2, no run folder. Each command in its own process (libsumo: one simulation per process)."""

import os
from pathlib import Path

import pytest
import torch
from gitsr.testing import PickleTrap
from tests import cli

TINY = ["--config", "madqn", "--trainer.max_epochs=1", "--data.warmup_steps=16", "--data.batch_size=8",
        "--data.buffer_size=100", "--data.train_every=8", "--trainer.enable_progress_bar=false"]


def gitsr(*args, cwd=None, env=None):
    return cli.gitsr(*args, cwd=cwd, env=env)


def csv_logger(save_dir: Path) -> list[str]:
    return ["--trainer.logger=lightning.pytorch.loggers.CSVLogger", f"--trainer.logger.save_dir={save_dir}"]


def error_line(proc) -> str:
    """The command's error: exit code 2, no traceback, the last line of stderr."""
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("gitsr "), proc.stderr[-3000:]
    return line


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A real checkpoint of a one-episode madqn fit on the off-ramp task (3 lanes: features of width 10)."""
    out = tmp_path_factory.mktemp("tiny")
    proc = gitsr("fit", *TINY, *csv_logger(out), cwd=out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = out.rglob("last.ckpt")
    return path


def test_evaluate_refuses_env_arguments_whose_widths_the_network_does_not_take(checkpoint):
    line = error_line(gitsr("evaluate", "--checkpoint", str(checkpoint), "--episodes", "1",
                            "--env-kwargs", '{"n_lanes": 4}'))
    assert line.startswith(f"gitsr evaluate: error: {checkpoint}'s network does not fit gitsr/HighwayOffRamp-v0 "
                           'with env arguments {"n_lanes": 4}: ')
    assert "features (14, 12)" in line and "180" in line and "150" in line  # 14 x 12 values, trained on 14 x 10


def test_a_checkpoint_evaluated_without_its_shield_drops_the_shields_rule(checkpoint, tmp_path):
    from gitsr.evaluation import resolve_policy

    data = torch.load(checkpoint, weights_only=True)
    data["datamodule_hyper_parameters"]["env_kwargs"] = {"cav_safety": "shield", "shield_hdv_cut_in": "ahead"}
    shielded = tmp_path / "shielded.ckpt"
    torch.save(data, shielded)
    assert resolve_policy(checkpoint=str(shielded), env_kwargs={"w_success": 0.0}).env_kwargs == {
        "cav_safety": "shield", "shield_hdv_cut_in": "ahead", "w_success": 0.0}
    # without the shield, its rule 2c setting would be refused (it needs the shield): it goes with the shield
    assert resolve_policy(checkpoint=str(shielded), env_kwargs={"cav_safety": "off"}).env_kwargs == {"cav_safety": "off"}
    with pytest.raises(ValueError, match="shield_hdv_cut_in='none' is a rule of the shield"):  # given: kept, refused
        resolve_policy(checkpoint=str(shielded), env_kwargs={"cav_safety": "off", "shield_hdv_cut_in": "none"})


def _other_task(checkpoint: Path, path: Path) -> Path:
    data = torch.load(checkpoint, weights_only=True)
    data["datamodule_hyper_parameters"]["env_id"] = "gitsr/HighwayMerge-v0"
    torch.save(data, path)
    return path


@pytest.mark.parametrize("kind", ["missing", "text", "crafted", "other-task", "widths"])
def test_fit_refuses_a_checkpoint_it_cannot_resume_before_any_run_folder(kind, request, tmp_path):
    path, extra, marker = tmp_path / "x.ckpt", [], tmp_path / "pwned"
    if kind == "text":
        path.write_text("not a checkpoint\n")
    elif kind == "crafted":
        torch.save({"state_dict": {}, "hyper_parameters": {"q_network": PickleTrap(marker)}}, path)
    elif kind == "other-task":
        _other_task(request.getfixturevalue("checkpoint"), path)
    elif kind == "widths":  # trained with 3 lanes, resumed with 4
        path, extra = request.getfixturevalue("checkpoint"), ["--data.env_kwargs.n_lanes=4"]
    line = error_line(gitsr("fit", *TINY, *csv_logger(tmp_path / "runs"), f"--ckpt_path={path}", *extra,
                            cwd=tmp_path))
    want = {"missing": f"ckpt_path: no checkpoint at {path}",
            "text": f"{path} is not a gitsr checkpoint: it is not a file torch.save wrote",
            "crafted": f"{path} is not a gitsr checkpoint: it holds objects other than tensors",
            "other-task": f"{path} was trained on gitsr/HighwayMerge-v0, and this run's env is gitsr/HighwayOffRamp-v0",
            "widths": f"{path}'s network has other widths than this run's: q_network.branches.0.encoder.net.0.weight "
                      "is (256, 150) in the checkpoint and (256, 180) here"}[kind]
    assert line.startswith(f"gitsr fit: error: {want}"), line
    assert not (tmp_path / "runs").exists() and not marker.exists()


@pytest.mark.parametrize("logger", ["csv", "wandb"])
def test_a_fit_failing_before_its_first_update_leaves_no_run_folder(logger, tmp_path):
    """SUMO refuses the option only when it starts, in the warm-up: after the loggers and the config made the
    run's folders. Those go; the folders of another run beside them stay."""
    runs, env = tmp_path / "runs", None
    if logger == "csv":
        other = runs / "madqn" / "version_0"
        other.mkdir(parents=True)
        (other / "metrics.csv").write_text("another run\n")
        where = csv_logger(runs)
    else:  # the recipes' own offline W&B logger
        env = {k: v for k, v in os.environ.items() if k != "WANDB_MODE"}
        where = [f"--trainer.logger.init_args.save_dir={runs}"]
    line = error_line(gitsr("fit", *TINY, *where, "--data.env_kwargs.sumo_args=[--no-such-option]", cwd=tmp_path,
                            env=env))
    assert line.startswith("gitsr fit: error: SUMO failed to load the scenario"), line
    if logger == "csv":
        assert [p.relative_to(runs).as_posix() for p in sorted(runs.rglob("*"))] == [
            "madqn", "madqn/version_0", "madqn/version_0/metrics.csv"]
    else:
        assert not runs.exists(), sorted(runs.rglob("*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == (["runs"] if logger == "csv" else [])
