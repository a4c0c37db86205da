"""The gitsr command, run as a user runs it (a subprocess: libsumo is one simulation per process)."""

import json
import subprocess
import sys

import pytest

from tests import cli


def gitsr(*args):
    return cli.gitsr(*args, timeout=300)


@pytest.mark.parametrize("policy", ["random", "sumo"])
def test_evaluate_prints_the_four_metrics(policy, tmp_path):
    out = tmp_path / "sub" / "eval.json"
    proc = gitsr("evaluate", "--policy", policy, "--episodes", "2", "--seed", "5", "--per-episode",
                 "--output", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert json.loads(out.read_text()) == result
    assert result["policy"] == policy and result["episodes"] == 2 and len(result["per_episode"]) == 2
    for name in ("success_rate", "collisions", "mean_speed", "return"):
        stats = result["metrics"][name]
        assert stats["min"] <= stats["mean"] <= stats["max"] and stats["std"] >= 0
    if policy == "sumo":
        assert result["metrics"]["success_rate"]["mean"] == 1.0
    # the same command gives the same figures
    again = json.loads(gitsr("evaluate", "--policy", policy, "--episodes", "2", "--seed", "5").stdout)
    assert again["metrics"] == result["metrics"]


def test_evaluate_rejects_bad_input():
    proc = gitsr("evaluate", "--policy", "greedy")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
    proc = gitsr("evaluate", "--policy", "random", "--episodes", "0")
    assert proc.returncode == 2 and "episodes must be at least 1" in proc.stderr


@pytest.mark.parametrize("command", [["evaluate", "--policy", "random", "--episodes", "2"],
                                     ["render", "--policy", "random"]])
def test_an_unwritable_output_is_refused_before_any_episode(command, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for output, match in ((tmp_path, "is a directory"), (blocker / "x.gif", "cannot write the output")):
        proc = gitsr(*command, "--output", str(output))
        assert proc.returncode == 2 and match in proc.stderr, proc.stderr
        assert proc.stdout == "" and "Traceback" not in proc.stderr  # no episode ran, no traceback


@pytest.mark.parametrize("content", [b"not a checkpoint\n", b""])
def test_a_file_that_is_not_a_checkpoint_is_one_line(content, tmp_path):
    path = tmp_path / "x.ckpt"
    path.write_bytes(content)
    for command in ("evaluate", "render"):
        proc = gitsr(command, "--checkpoint", str(path))
        assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr
        assert f"{path} is not a gitsr checkpoint" in proc.stderr


def test_a_crafted_checkpoint_runs_no_code(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.ckpt"
    code = (f"import pathlib, torch\nclass E:\n    def __reduce__(self):\n        return (pathlib.Path.touch, "
            f"(pathlib.Path({str(marker)!r}),))\ntorch.save({{'state_dict': {{}}, 'hyper_parameters': "
            f"{{'q_network': E()}}}}, {str(path)!r})")
    subprocess.run([sys.executable, "-c", code], check=True)
    proc = gitsr("evaluate", "--checkpoint", str(path), "--episodes", "1")
    assert proc.returncode == 2 and "not a gitsr checkpoint" in proc.stderr
    assert not marker.exists()


@pytest.mark.parametrize("command", ["validate", "test", "predict", "fti"])
def test_only_working_subcommands_are_offered(command):
    proc = gitsr(command)
    assert proc.returncode == 2 and "invalid choice" in proc.stderr and "'fit'" in proc.stderr


def main_error(capsys, *args):
    """``gitsr <args>`` run in this process (for refusals made before any env exists): its one-line error."""
    from gitsr.cli import main

    with pytest.raises(SystemExit) as done:
        main([*args, "--torch-threads", "0"])
    err = capsys.readouterr().err
    assert done.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("command", ["evaluate", "render"])
@pytest.mark.parametrize("args, message", [
    (["--env", "gitsr/Nope-v0"], "unknown env id 'gitsr/Nope-v0'; the gitsr tasks are: gitsr/HighwayOffRamp-v0, "
                                 "gitsr/HighwayMerge-v0"),
    (["--env", "gitsr/HighwayOfframp-v0"], "(did you mean gitsr/HighwayOffRamp-v0?)"),
    (["--env", "CartPole-v1"], "CartPole-v1 is a gymnasium env but not a gitsr task; the tasks are: "
                               "gitsr/HighwayOffRamp-v0, gitsr/HighwayMerge-v0"),
    (["--env-kwargs", "[1, 2]"], "--env-kwargs must be a JSON object of the env's keyword arguments"),
    (["--env-kwargs", "5"], "--env-kwargs must be a JSON object of the env's keyword arguments"),
    (["--env-kwargs", "not json"], "--env-kwargs is not JSON"),
    (["--env-kwargs", '{"n_hdv": 6}'], "gitsr/HighwayOffRamp-v0 (HighwayOffRampEnv) takes no argument 'n_hdv' "
                                      "(did you mean 'n_hdvs'?)"),
    (["--env", "gitsr/HighwayMerge-v0", "--env-kwargs", '{"exits": [1]}'], "takes no argument 'exits'"),
])
def test_a_bad_env_or_env_argument_is_one_line_before_any_env(command, args, message, capsys, tmp_path):
    output = tmp_path / "new" / ("x.gif" if command == "render" else "x.json")
    err = main_error(capsys, command, "--policy", "keep", *args, "--output", str(output))
    assert err.startswith(f"gitsr {command}: error: ") and message in err
    assert list(tmp_path.iterdir()) == []  # the output's folder is made only once there is something to write


def test_render_refuses_a_render_mode_of_its_own(capsys):
    for mode in ("human", "rgb_array"):
        err = main_error(capsys, "render", "--policy", "keep", "--env-kwargs", json.dumps({"render_mode": mode}))
        assert err.startswith("gitsr render: error: render sets the env's render_mode itself") and repr(mode) in err


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_a_speed_margin_is_refused_for_a_reference_policy_and_out_of_range(command, capsys, tmp_path):
    output = tmp_path / "new" / ("x.gif" if command == "render" else "x.json")
    err = main_error(capsys, command, "--policy", "keep", "--speed-margin", "0.02", "--output", str(output))
    assert err.startswith(f"gitsr {command}: error: speed_margin is a learned policy's")
    err = main_error(capsys, command, "--policy", "keep", "--speed-margin", "1", "--output", str(output))
    assert err.startswith(f"gitsr {command}: error: speed_margin must be a number in [0, 1)")
    assert list(tmp_path.iterdir()) == []


def test_a_refused_video_format_leaves_no_folder(capsys, tmp_path):
    err = main_error(capsys, "render", "--policy", "keep", "--output", str(tmp_path / "newdir" / "x.png"))
    assert "render writes .gif or .mp4 videos" in err
    assert not (tmp_path / "newdir").exists()


@pytest.mark.parametrize("args, message", [
    (["--config", "quick", "--data.nope=1"],
     "Parser key \"data\": gitsr.rl.ReplayDataModule: Option 'nope' is not accepted"),
    (["--config", "quick", "--data.num_envs=two"],
     "Parser key \"data\": gitsr.rl.ReplayDataModule: Parser key \"num_envs\": Expected a <class 'int'>. Got value: two"),
    (["--config", "mappo", "--data.buffer_size=10"],
     "Parser key \"data\": gitsr.rl.RolloutDataModule: Option 'buffer_size' is not accepted"),
    (["--config", "quick", "--data.class_path=gitsr.rl.RolloutDataModule"],
     "MADQN does not learn on-policy"),
])
def test_a_bad_fit_argument_is_one_line_naming_it(args, message, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gitsr.cli", "fit", *args, "--trainer.logger=false",
                           "--trainer.max_epochs=1"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"gitsr fit: error: {message}"), last
    if "class_path" not in args[-1]:  # refused while parsing: nothing but the line
        assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert not (tmp_path / "runs").exists() and "Traceback" not in proc.stderr
