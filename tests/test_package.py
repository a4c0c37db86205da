"""Importing gitsr is cheap and needs no SUMO set-up."""

import os
import subprocess
import sys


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
