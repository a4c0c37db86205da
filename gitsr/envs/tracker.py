"""Each CAV's status over an episode: the one owner of status changes.

The env reports what SUMO says happened (a departure, a collision, an arrival) and what the task's
hooks answer (a CAV is done where it is now, it reached the task's milestone); the tracker applies
the change and keeps what changed in the current step, so that the reward and the metrics read it
from here and hold no copy of their own.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Sequence

import numpy as np

__all__ = ["CavStatus", "CavTracker", "PENDING", "DRIVING", "EXITED", "COLLIDED", "LEFT_END", "ABSENT"]


class CavStatus(IntEnum):
    """Codes of ``info["cav_status"]``."""

    PENDING = 0  #: not yet on the road
    DRIVING = 1  #: on the road
    EXITED = 2  #: reached its goal (its ramp, the road's end): success
    COLLIDED = 3  #: removed after a collision
    LEFT_END = 4  #: failed otherwise: drove off the road's end having missed its ramp, or could not merge
    ABSENT = 5  #: not in this episode's hand-made scenario (not counted in the metrics)


# CavStatus codes as plain ints for the per-step NumPy work: comparing an array with an IntEnum member costs
# NumPy several failed attribute look-ups on the enum class (about 20 us a step of 200, measured)
PENDING, DRIVING, EXITED, COLLIDED, LEFT_END, ABSENT = (int(s) for s in CavStatus)

class CavTracker:
    """The statuses of ``n_cavs`` CAVs in one episode, and what changed in the current step.

    Attributes:
        status: ``(n_cavs,)`` int64 :class:`CavStatus` codes.
        collided: per CAV, the collisions it was in in the current step.
        exited: the CAVs that reached their goal in the current step.
        reached: the CAVs that reached the task's milestone (the merge task's merge) in the current step.
        n_collisions: the collisions involving a CAV in the current step (a crash of two CAVs is one).
        collisions: the same, over the episode.
    """

    def __init__(self, n_cavs: int) -> None:
        self.n_cavs = n_cavs
        self.start((), ())

    def start(self, cavs: Sequence[int], milestone_due: Sequence[int]) -> None:
        """A new episode with CAVs ``cavs`` in it (the others ``ABSENT``), those of ``milestone_due`` having
        the task's milestone to reach."""
        self.status = np.full(self.n_cavs, ABSENT, np.int64)
        self.status[list(cavs)] = PENDING
        self._due = set(milestone_due)  # CAVs that have the milestone still to reach
        self.collisions = 0
        self.begin()

    def begin(self) -> None:
        """A new step: the events reported next are its own. (The reset's warm-up ends in the step the first CAV
        departs, so no exit, merge or collision of a CAV happens before the first step.)"""
        self.collided = [0] * self.n_cavs
        self.exited: list[int] = []
        self.reached: list[int] = []
        self.n_collisions = 0

    def depart(self, i: int) -> None:
        self.status[i] = DRIVING

    def collide(self, cavs: list[int]) -> None:
        """One collision, of the CAVs ``cavs`` (one or two; with an HDV or each other): they are done."""
        self.status[cavs] = COLLIDED
        for i in cavs:
            self.collided[i] += 1
        self.n_collisions += 1
        self.collisions += 1

    def finish(self, i: int, status: int) -> None:
        """CAV ``i`` is done with ``status`` (``EXITED`` or ``LEFT_END``), where it is on the road or having left it."""
        self.status[i] = status
        if status == EXITED:
            self.exited.append(i)

    def milestone_due(self, i: int) -> bool:
        return i in self._due

    def reach_milestone(self, i: int) -> None:
        self._due.discard(i)
        self.reached.append(i)

    @property
    def all_done(self) -> bool:
        """Every CAV done or absent."""
        return bool(self.status.min() >= EXITED)
