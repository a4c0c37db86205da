"""Observation arrays on hand-built scenes (no simulator needed)."""

import numpy as np
import pytest

from gitsr.envs.observation import MIN_OCCUPIED, ObservationBuilder, SceneGeometry, VehicleState, build_observation
from tests.envs.reference import reference_observation

GEO = SceneGeometry(road_length=400.0, n_lanes=3, v_max=25.0, n_cavs=2, n_exits=2)


def scene(rows, n_slots=5):
    """rows: (slot, x, v, lane, vtype) of the present vehicles."""
    s = VehicleState.empty(n_slots)
    for k, x, v, lane, vtype in rows:
        s.present[k], s.x[k], s.v[k], s.lane[k], s.vtype[k] = True, x, v, lane, vtype
    return s


def test_shapes_and_dtypes():
    obs = build_observation(scene([(0, 100.0, 10.0, 1, 1)]), GEO)
    assert obs["agent_grid"].shape == (2, 3, 51) and obs["agent_grid"].dtype == np.float32
    assert obs["scene_grid"].shape == (3, 200) and obs["scene_grid"].dtype == np.float32
    assert obs["scene_ego"].shape == (2, 2) and obs["scene_ego"].dtype == np.int64
    assert obs["features"].shape == (5, 10) and obs["features"].dtype == np.float32
    assert obs["adjacency"].shape == (5, 5) and obs["adjacency"].dtype == np.int8
    assert obs["vehicle_mask"].tolist() == [1, 0, 0, 0, 0]
    assert obs["cav_mask"].tolist() == [1, 0, 0, 0, 0]
    assert obs["agent_mask"].tolist() == [1, 0]


def test_agent_grid_cells_by_hand():
    # CAV 0 at x=100 in lane 1 (10 m/s); HDV 2 at x=110 in lane 2 (5 m/s); HDV 3 at x=160 (out of range)
    obs = build_observation(scene([(0, 100.0, 10.0, 1, 1), (2, 110.0, 5.0, 2, 3), (3, 160.0, 20.0, 0, 3)]), GEO)
    g = obs["agent_grid"][0]
    # the ego's body [95, 100] relative [-5, 0] m: columns 25 + round(-2.5)=23 (floor(-2.0)) .. 25
    assert np.allclose(g[1, 23:26], 0.4) and g[1].sum() == pytest.approx(1.2)
    # the HDV's body [105, 110] relative [5, 10] m: columns floor(3.0)+25=28 .. floor(5.5)+25=30
    assert np.allclose(g[2, 28:31], 0.2) and g[2].sum() == pytest.approx(0.6)
    assert g[0].sum() == 0  # HDV 3 is 60 m ahead: outside +-50 m
    assert not obs["agent_grid"][1].any()  # CAV 1 absent


def test_stopped_vehicle_still_occupies():
    obs = build_observation(scene([(0, 100.0, 0.0, 0, 1)]), GEO)
    assert obs["agent_grid"][0, 0, 25] == pytest.approx(MIN_OCCUPIED)


def test_scene_grid_and_ego():
    obs = build_observation(scene([(0, 100.0, 10.0, 1, 1), (1, 251.0, 25.0, 0, 2), (2, 3.0, 5.0, 2, 3)]), GEO)
    sg = obs["scene_grid"]
    assert np.allclose(sg[1, 47:51], 0.4) and sg[1].sum() == pytest.approx(1.6)  # [95, 100] -> cells 47..50
    assert np.allclose(sg[0, 123:126], 1.0)  # [246, 251] -> 123..125
    assert np.allclose(sg[2, 0:2], 0.2) and sg[2].sum() == pytest.approx(0.4)  # body sticks out before x=0
    assert obs["scene_ego"].tolist() == [[1, 50], [0, 125]]


def test_features_and_headways_by_hand():
    obs = build_observation(scene([(0, 100.0, 10.0, 1, 1), (2, 110.0, 5.0, 2, 3), (3, 60.0, 20.0, 1, 3),
                                   (4, 100.0, 0.0, 0, 3)]), GEO)
    f = obs["features"]
    ahead, behind = f[0, 4:7], f[0, 7:10]
    assert f[0, :4].tolist() == pytest.approx([0.25, 0.4, 2, 1])
    # lane 0: HDV 4 level with the CAV counts as ahead at 0; lane 2: HDV 2 10 m ahead; lane 1: nobody ahead
    assert ahead.tolist() == pytest.approx([0.0, 1.0, 10 / 400])
    assert behind.tolist() == pytest.approx([1.0, 40 / 400, 1.0])
    assert f[3, 4 + 1] == pytest.approx(40 / 400)  # HDV 3 sees the CAV 40 m ahead in its lane
    assert not f[1].any()  # absent CAV 1: zeros


def test_adjacency_by_hand():
    obs = build_observation(scene([(0, 100.0, 10.0, 1, 1), (1, 300.0, 10.0, 1, 2), (2, 140.0, 5.0, 2, 3),
                                   (3, 200.0, 20.0, 1, 3), (4, 150.0, 5.0, 0, 3)]), GEO)
    a = obs["adjacency"]
    assert (a == a.T).all()
    assert a[0, 0] == a[1, 1] == a[0, 1] == 1  # self loops, CAV-CAV at any distance
    assert a[0, 2] == 1 and a[0, 4] == 1  # 40 m and 50 m (range is inclusive)
    assert a[0, 3] == 0 and a[1, 2] == 0  # 100 m, 160 m
    assert a[2, 3] == a[2, 2] == 0  # no HDV-HDV edges, no HDV self loops


@pytest.mark.parametrize("seed", range(20))
def test_matches_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    geo = SceneGeometry(road_length=400.0, n_lanes=3, v_max=25.0, n_cavs=4, n_exits=2)
    s = VehicleState.empty(14)
    s.present[:] = rng.random(14) < 0.7
    s.x[:] = rng.uniform(0, 400, 14)
    s.v[:] = rng.uniform(0, 25, 14)
    s.lane[:] = rng.integers(0, 3, 14)
    s.vtype[:] = [1, 1, 2, 2] + [3] * 10
    got, want = ObservationBuilder(geo)(s), reference_observation(s, geo)
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-6, atol=1e-7, err_msg=key)


def test_permuting_hdv_slots_permutes_rows():
    rng = np.random.default_rng(0)
    s = VehicleState.empty(5)
    s.present[:] = True
    s.x[:] = rng.uniform(50, 350, 5)
    s.v[:] = rng.uniform(0, 25, 5)
    s.lane[:] = rng.integers(0, 3, 5)
    s.vtype[:] = [1, 2, 3, 3, 3]
    perm = np.array([0, 1, 4, 2, 3])
    t = VehicleState(s.present[perm], s.x[perm], s.v[perm], s.lane[perm], s.length[perm], s.vtype[perm])
    a, b = build_observation(s, GEO), build_observation(t, GEO)
    np.testing.assert_array_equal(b["features"], a["features"][perm])
    np.testing.assert_array_equal(b["adjacency"], a["adjacency"][np.ix_(perm, perm)])
    np.testing.assert_array_equal(b["agent_grid"], a["agent_grid"])
    np.testing.assert_array_equal(b["scene_grid"], a["scene_grid"])


def test_geometry_validation():
    with pytest.raises(ValueError, match="odd"):
        SceneGeometry(road_length=400.0, n_lanes=3, v_max=25.0, n_cavs=4, n_exits=2, grid_cells=50)
    with pytest.raises(ValueError, match="fewer"):
        ObservationBuilder(GEO)(VehicleState.empty(1))
