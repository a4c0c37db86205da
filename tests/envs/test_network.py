"""The road built by netconvert: geometry and lane lookups."""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import sumolib

from gitsr.envs.network import build_network, cached_network, default_cache_root


def test_diverges_sit_on_the_exits(tmp_path):
    net = build_network(tmp_path, length=400.0, n_lanes=3, exits=(250.0, 370.0))
    road = sumolib.net.readNet(str(net.net_file), withInternal=True)
    for k, x in enumerate((250.0, 370.0)):
        end = road.getEdge(f"main{k}").getLanes()[0].getShape()[-1]
        assert end[0] == pytest.approx(x, abs=0.01)
    assert road.getEdge("main0").getLanes()[0].getShape()[0][0] == pytest.approx(0.0)
    assert road.getEdge("main2").getLanes()[0].getShape()[-1][0] == pytest.approx(400.0)
    assert len(road.getEdge("main1").getLanes()) == 3 and len(road.getEdge("ramp1").getLanes()) == 1
    # only the rightmost lane leads onto each ramp
    to_ramp = [c.getFromLane().getIndex() for c in road.getEdge("main0").getOutgoing()[road.getEdge("ramp1")]]
    assert to_ramp == [0]
    assert net.ramp_lane["ramp1_0"] == 1 and net.ramp_lane["ramp2_0"] == 2
    assert {net.main_lane[f"main1_{i}"] for i in range(3)} == {0, 1, 2}
    assert net.locate(300.0) == (1, pytest.approx(300.0 - net.edge_start["main1"]))


def test_other_geometry(tmp_path):
    net = build_network(tmp_path, length=600.0, n_lanes=4, exits=(200.0, 350.0, 500.0), v_max=30.0)
    assert net.main_edges == ("main0", "main1", "main2", "main3")
    assert net.exit_route(2, 0) == ["main0", "main1", "ramp2"]
    assert sum(1 for lane in net.main_lane if lane.startswith("main")) == 16


@pytest.mark.parametrize("kwargs, match", [
    ({"exits": (370.0, 250.0)}, "increasing"),
    ({"exits": (250.0, 390.0)}, "25 m"),
    ({"exits": ()}, "at least one exit"),
    ({"n_lanes": 0}, "n_lanes"),
    ({"length": -1.0}, "positive"),
])
def test_bad_geometry_is_named(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_network(tmp_path, **kwargs)


def test_cache_reuses_a_build(tmp_path):
    a = cached_network(tmp_path, length=400.0, n_lanes=3, exits=(250.0, 370.0), v_max=25.0)
    mtime = a.net_file.stat().st_mtime_ns
    b = cached_network(tmp_path, length=400.0, n_lanes=3, exits=[250, 370], v_max=25.0)
    assert b == a and b.net_file.stat().st_mtime_ns == mtime
    c = cached_network(tmp_path, length=400.0, n_lanes=2, exits=(250.0, 370.0), v_max=25.0)
    assert c.net_file != a.net_file and c.n_lanes == 2


def test_a_truncated_cache_entry_is_rebuilt(tmp_path):
    a = cached_network(tmp_path, length=400.0, n_lanes=3, exits=(250.0, 370.0), v_max=25.0)
    meta = a.net_file.with_name("network.json")
    meta.write_text(meta.read_text()[:40])  # as a kill during the write would leave it
    b = cached_network(tmp_path, length=400.0, n_lanes=3, exits=(250.0, 370.0), v_max=25.0)
    assert b == a and json.loads(meta.read_text())["n_lanes"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [a.net_file.parent.name]  # nothing left aside


def test_an_unwritable_cache_folder_is_named(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")  # a folder below a file cannot be made, even by root
    with pytest.raises(RuntimeError, match="network_cache"):
        cached_network(blocker / "cache", length=400.0, n_lanes=3, exits=(250.0, 370.0), v_max=25.0)


def test_an_unwritable_default_cache_falls_back_to_a_temporary_folder(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    with pytest.warns(RuntimeWarning, match="XDG_CACHE_HOME"):
        root = default_cache_root()
    assert root.is_relative_to(tmp_path / "tmp")
    net = cached_network(root, length=400.0, n_lanes=3, exits=(250.0, 370.0), v_max=25.0)
    assert net.net_file.is_file()


def test_the_observation_kernel_works_without_a_writable_numba_cache(tmp_path):
    """numba finds no place for its cache (a read-only install and home): compiled per process instead."""
    code = ("import numpy as np; from gitsr.testing import random_obs; "
            "print(random_obs(np.random.default_rng(0))['agent_grid'].shape)")
    env = {**os.environ, "NUMBA_CACHE_LOCATOR_CLASSES": "ZipCacheLocator"}  # the only locator, and it never applies
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300,
                          cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "(4, 3, 51)"
