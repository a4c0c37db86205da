"""Importing gitsr is cheap and needs no SUMO set-up."""

import os
import subprocess
import sys

import pytest


def test_import_needs_no_sumo_home_and_starts_nothing():
    env = {k: v for k, v in os.environ.items() if k != "SUMO_HOME"}
    code = ("import sys, gitsr, gymnasium; "
            "assert gitsr.ENV_ID in gymnasium.registry; "
            "heavy = [m for m in ('libsumo', 'torch', 'numba', 'gitsr.envs.highway_offramp') if m in sys.modules]; "
            "assert not heavy, heavy")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_env_runs_without_sumo_home(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "SUMO_HOME"}
    code = ("import gymnasium as gym, gitsr; e = gym.make(gitsr.ENV_ID, network_cache=%r); e.reset(seed=0); "
            "e.step([4, 4, 4, 4]); e.close()" % str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.xdist_group("ray")  # it runs a grid on a local Ray: never beside the Ray tests of tests/experiments
def test_a_wheel_installed_into_a_fresh_venv_carries_its_recipes_and_experiments(tmp_path):
    """`pip install .` (a wheel, not editable): recipes and experiment configs by name, from any folder."""
    import json
    import site
    import sysconfig
    from pathlib import Path

    repo = Path(__file__).parents[1]
    dist = tmp_path / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(dist), str(repo)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = dist.glob("gitsr-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    purelib = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    # the dependencies from this venv's site-packages, by a .pth: its editable gitsr is not seen there
    deps = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]] if Path(p).is_dir()]
    (purelib / "deps.pth").write_text("\n".join(sorted(set(deps))) + "\n")
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q",
                              str(wheel)], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "WANDB_MODE": "disabled"}

    where = subprocess.run([str(python), "-c", "import gitsr; print(gitsr.__file__)"], capture_output=True, text=True,
                           cwd=elsewhere, env=env)
    assert where.stdout.strip().startswith(str(purelib)), where.stdout + where.stderr  # the wheel, not the checkout
    gitsr_bin = venv / "bin" / "gitsr"
    shown = subprocess.run([str(gitsr_bin), "fit", "--config", "gitsr", "--print_config"], capture_output=True, text=True,
                           cwd=elsewhere, env=env, timeout=300)
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert "SceneTransformer" in shown.stdout and "warmup_steps: 20000" in shown.stdout
    by_path = subprocess.run([str(gitsr_bin), "fit", "--config", str(purelib / "gitsr" / "recipes" / "madqn.yaml"),
                              "--print_config"], capture_output=True, text=True, cwd=elsewhere, env=env, timeout=300)
    assert by_path.returncode == 0 and "TokenMLP" in by_path.stdout
    grid = elsewhere / "tiny.yaml"
    grid.write_text(json.dumps({"name": "tiny", "recipes": ["madqn"], "seeds": [0], "references": [],
                                "eval_episodes": 1, "overrides": {"trainer.max_epochs": 1, "data.warmup_steps": 50,
                                                                  "data.buffer_size": 500}}))
    run = subprocess.run([str(gitsr_bin), "experiment", "--config", str(grid)], capture_output=True, text=True,
                         cwd=elsewhere, env=env, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert (elsewhere / "runs" / "experiments" / "tiny" / "trials" / "madqn-seed0" / "eval.json").is_file()
    shipped = subprocess.run([str(python), "-c", "from gitsr.experiments import ExperimentConfig; "
                              "print(ExperimentConfig.from_yaml('smoke').recipes)"], capture_output=True, text=True,
                             cwd=elsewhere, env=env)
    assert shipped.stdout.strip() == "['gitsr', 'madqn']", shipped.stderr
