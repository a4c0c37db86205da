"""The gitsr command, run as a user runs it (a subprocess: libsumo is one simulation per process)."""

import json
import subprocess
import sys

import pytest


def gitsr(*args):
    return subprocess.run([sys.executable, "-m", "gitsr.cli", *args], capture_output=True, text=True, timeout=300)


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
