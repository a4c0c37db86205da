"""Helpers for the tests and the benchmarks (as ``torch_geometric.testing``): observation batches
with the off-ramp env's exact layout built without SUMO, and a bare DQN update timer."""

import statistics
import time
from pathlib import Path

import numpy as np
import torch

from gitsr.envs.observation import ObservationBuilder, SceneGeometry, VehicleState

__all__ = ["GEO", "N_VEHICLES", "random_obs", "obs_batch", "permute_cavs", "scene", "place_cavs", "PickleTrap",
           "time_updates", "rss_mib"]

GEO = SceneGeometry(road_length=400.0, n_lanes=3, v_max=25.0, n_cavs=4, n_exits=2)
N_VEHICLES = 14


def random_obs(rng: np.random.Generator, p_present: float = 0.8) -> dict:
    s = VehicleState.empty(N_VEHICLES)
    s.present[:] = rng.random(N_VEHICLES) < p_present
    s.present[0] = True
    s.x[:] = rng.uniform(5, 395, N_VEHICLES)
    s.v[:] = rng.uniform(0, 25, N_VEHICLES)
    s.lane[:] = rng.integers(0, 3, N_VEHICLES)
    s.vtype[:] = [1, 1, 2, 2] + [3] * 10
    return ObservationBuilder(GEO)(s)


def obs_batch(batch: int = 3, seed: int = 0, p_present: float = 0.8) -> dict:
    rng = np.random.default_rng(seed)
    samples = [random_obs(rng, p_present) for _ in range(batch)]
    return {k: torch.from_numpy(np.stack([s[k] for s in samples])) for k in samples[0]}


def scene(*vehicles: tuple[float, float, int]) -> VehicleState:
    """A hand-built scene: ``(x, v, lane)`` per slot, every vehicle 5 m long and present."""
    s = VehicleState.empty(len(vehicles))
    s.present[:] = True
    for k, (x, v, lane) in enumerate(vehicles):
        s.x[k], s.v[k], s.lane[k] = x, v, lane
    return s


def place_cavs(env, rows) -> None:
    """Put a hand-built scene into a built env's state (no SUMO step): ``(slot, x, lane)`` of the CAVs on the road,
    every other slot off it; for the env's potentials and masks, which read only that state."""
    s = VehicleState.empty(env.n_vehicles)
    for k, x, lane in rows:
        s.present[k], s.x[k], s.lane[k] = True, x, lane
    env._state = s


def permute_cavs(obs: dict, perm: list[int]) -> dict:
    """The same scene with the CAV slots reordered (HDV slots unchanged)."""
    p = torch.tensor(perm)
    full = torch.cat([p, torch.arange(len(perm), N_VEHICLES)])
    out = dict(obs)
    for k in ("agent_grid", "scene_ego", "agent_mask"):
        out[k] = obs[k][:, p]
    for k in ("features", "vehicle_mask", "cav_mask"):
        out[k] = obs[k][:, full]
    out["adjacency"] = obs["adjacency"][:, full][:, :, full]
    return out


def time_updates(module, batches: list[dict], skip: int = 10) -> float:
    """Median seconds of one bare update of ``module`` (a learner whose ``loss(batch)`` gives a ``.loss``: MADQN,
    QMIX, MAPPO): the loss, backward, gradient clipping at 10 of its trained parameters and an optimizer step,
    without Lightning; the first ``skip`` are warm-up."""
    opt = module.configure_optimizers()
    trained = [p for p in module.parameters() if p.requires_grad]
    times = []
    for b in batches:
        t0 = time.perf_counter()
        loss = module.loss(b).loss
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, 10.0)
        opt.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[skip:])


def rss_mib() -> float:
    """This process's resident memory in MiB (Linux: ``/proc/self/statm``)."""
    import os

    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class PickleTrap:
    """An object whose unpickling touches ``marker``: saved into a checkpoint, it shows whether loading the
    file ran code from it (the file exists afterwards) or refused it."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))

