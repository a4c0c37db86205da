"""The per-CAV action: a lateral part and a longitudinal part, ``action = N_LON * lat + lon``."""

from __future__ import annotations

__all__ = ["LAT_LEFT", "LAT_KEEP", "LAT_RIGHT", "LON_ACCELERATE", "LON_MAINTAIN", "LON_DECELERATE", "N_LAT", "N_LON",
           "N_ACTIONS", "KEEP", "LANE_CHANGE", "compose", "split"]

LAT_LEFT, LAT_KEEP, LAT_RIGHT = 0, 1, 2  #: change left, keep lane, change right
LON_ACCELERATE, LON_MAINTAIN, LON_DECELERATE = 0, 1, 2  #: accelerate, maintain speed, decelerate
N_LAT = N_LON = 3
N_ACTIONS = N_LAT * N_LON  #: 9 actions per CAV

#: the lane index change of each lateral part (lane 0 is the rightmost)
LANE_CHANGE = {LAT_LEFT: +1, LAT_KEEP: 0, LAT_RIGHT: -1}


def compose(lat: int, lon: int) -> int:
    """The action of a lateral and a longitudinal part."""
    return N_LON * lat + lon


def split(action: int) -> tuple[int, int]:
    """``(lat, lon)`` of an action."""
    return divmod(int(action), N_LON)


KEEP = compose(LAT_KEEP, LON_MAINTAIN)  #: keep lane, keep speed (4)
