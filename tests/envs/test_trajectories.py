"""Every recorded episode of both tasks (``tests/envs/trajectories.py``) replays bit for bit."""

import json

import pytest

from tests.envs.trajectories import DATA, episodes, key, run_episode

RECORDED = json.loads(DATA.read_text())


def test_every_case_is_recorded():
    assert sorted(RECORDED) == sorted(key(*e) for e in episodes())


@pytest.mark.parametrize("episode", episodes(), ids=lambda e: key(*e))
def test_replays_bit_for_bit(episode, tmp_path_factory):
    got = run_episode(*episode, network_cache=tmp_path_factory.getbasetemp() / "networks")
    want = RECORDED[key(*episode)]
    assert got["steps"] == want["steps"]
    assert got["metrics"] == want["metrics"]
    assert got["digest"] == want["digest"]
