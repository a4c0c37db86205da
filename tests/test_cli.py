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
