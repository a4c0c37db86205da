"""Rewards: each CAV's own terms are the only source; the team's reward is a declared reduction of them.

A task declares its :class:`Term` s (name, how the team's value follows from the CAVs' ones) and
their weights, and computes each CAV's raw value of each term every step with the functions here.
:class:`Reward` then gives the team's terms (``info["reward_<name>"]``), the team's reward (their
weighted sum: the env's scalar reward, the paper's shared one) and each CAV's own reward (the same
weighted sum of its own terms: ``info["cav_reward"]``), so that the two can never disagree about
what a term is.

A CAV's value of a term is its raw value divided by the term's ``scale``. The reductions:

- ``"mean_of_present"``: the mean over the CAVs on the road (0 if none) of the raw values, divided by
  the scale (``R_speed``: the mean ``v`` of present CAVs over ``v_max``);
- ``"sum"``: the sum over the CAVs (``R_intention``, ``R_success``, ``R_merge``);
- ``"per_collision"``: minus the collisions involving a CAV, each counted once; a CAV's own value is
  minus the collisions it was in, so a crash of two CAVs is ``-1`` for each of them and for the team.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from gitsr.envs.observation import VehicleState
from gitsr.envs.tracker import CavTracker

__all__ = ["Term", "Reward", "REDUCTIONS", "speed", "collision", "intention", "flags"]

REDUCTIONS = ("sum", "mean_of_present", "per_collision")


@dataclass(frozen=True)
class Term:
    """One reward term: its ``name`` (``info["reward_<name>"]``), how the team's value follows from the CAVs'
    (``reduction``, one of :data:`REDUCTIONS`) and the ``scale`` a raw value is divided by."""

    name: str
    reduction: str = "sum"
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.reduction not in REDUCTIONS:
            raise ValueError(f"Term {self.name!r}: reduction must be one of {list(REDUCTIONS)}, got {self.reduction!r}")


class Reward:
    """The weighted sum of a task's terms, for the team and for each CAV.

    Args:
        terms: every term the task reports (a term with no weight is reported and not summed).
        weights: term name -> weight, in the order of the sum.
    """

    def __init__(self, terms: Sequence[Term], weights: Mapping[str, float]) -> None:
        self.terms = tuple(terms)
        names = [t.name for t in self.terms]
        unknown = sorted(set(weights) - set(names))
        if unknown:
            raise ValueError(f"weights for unknown terms {unknown}; the terms are {names}")
        self.weights = dict(weights)
        scales = {t.name: t.scale for t in self.terms}
        self._weighted = [(name, float(weight), scales[name]) for name, weight in self.weights.items()]

    def __call__(self, raw: Mapping[str, list[float]], present: list[bool],
                 n_collisions: int) -> tuple[dict[str, float], float, np.ndarray]:
        """``(team terms, team reward, (n_cavs,) CAV rewards)`` from each CAV's raw values of each term
        (``raw[name][i]``), which CAVs are on the road and the step's collisions involving a CAV."""
        team: dict[str, float] = {}
        for term in self.terms:
            values, scale = raw[term.name], term.scale
            if term.reduction == "mean_of_present":
                on_road = [v for v, p in zip(values, present) if p]
                team[term.name] = sum(on_road) / len(on_road) / scale if on_road else 0.0
            elif term.reduction == "per_collision":
                team[term.name] = -float(n_collisions)
            else:
                team[term.name] = sum(values) / scale if scale != 1.0 else float(sum(values))
        reward = 0.0  # 0.0 + w1 t1 + w2 t2 + ... is w1 t1 + w2 t2 + ... to the last bit
        own = [0.0] * len(present)
        for name, weight, scale in self._weighted:
            reward += weight * team[name]
            values = raw[name]
            if scale == 1.0:
                own = [o + weight * v for o, v in zip(own, values)]
            else:
                own = [o + weight * (v / scale) for o, v in zip(own, values)]
        return team, reward, np.array(own, np.float64)


# ---------------------------------------------------------------- each CAV's raw values of the common terms
def speed(state: VehicleState, n_cavs: int) -> list[float]:
    """Each CAV's speed ``v`` (m/s) where it is on the road, else 0 (``Term("speed", "mean_of_present", v_max)``)."""
    present, v = state.present[:n_cavs].tolist(), state.v[:n_cavs].tolist()
    return [v[i] if present[i] else 0.0 for i in range(n_cavs)]


def collision(tracker: CavTracker) -> list[float]:
    """Minus the collisions each CAV was in this step (``Term("collision", "per_collision")``)."""
    return [-float(c) for c in tracker.collided]


def intention(state: VehicleState, n_cavs: int, exit_x: list[float], length: float) -> list[float]:
    """The paper's ``R_intention`` per CAV: ``1 - I / L_I`` for a CAV on the road in lane 0 at a distance
    ``0 <= I <= L_I`` before its own exit (``exit_x[i]``), else 0 (a CAV past its exit earns none)."""
    present, x, lane = state.present[:n_cavs].tolist(), state.x[:n_cavs].tolist(), state.lane[:n_cavs].tolist()
    out = [0.0] * n_cavs
    for i in range(n_cavs):
        dist = exit_x[i] - x[i]
        if present[i] and lane[i] == 0 and 0.0 <= dist <= length:
            out[i] = 1.0 - dist / length
    return out


def flags(n_cavs: int, which: list[int]) -> list[float]:
    """1 for each CAV of ``which`` (those that took their ramp, merged, ... in the step), else 0."""
    out = [0.0] * n_cavs
    for i in which:
        out[i] = 1.0
    return out
