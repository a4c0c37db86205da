"""Top-down RGB frames of the off-ramp scene, drawn with Pillow."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

__all__ = ["TopDownRenderer", "VEHICLE_COLOURS"]

# HDVs green; CAVs by target exit, as in the paper's figures: exit 1 yellow, exit 2 blue (then more)
VEHICLE_COLOURS = {"hdv": (40, 160, 60), 1: (235, 190, 20), 2: (40, 100, 235), 3: (220, 80, 200), 4: (150, 60, 240)}
_ROAD, _MARKING, _BACKGROUND, _CRASH = (90, 90, 90), (235, 235, 235), (245, 245, 240), (220, 30, 30)


@dataclass(frozen=True)
class TopDownRenderer:
    """Draws lanes, vehicles and collision marks in metres scaled to pixels.

    Args:
        lane_shapes: polylines ``[(x, y), ...]`` of every lane, junction lanes included.
        lane_width: metres (SUMO's default 3.2).
        scale: pixels per metre (default ``3``).
        margin: pixels around the road (default ``10``).
        header: pixels of the text band on top (default ``16``).
    """

    lane_shapes: tuple[tuple[tuple[float, float], ...], ...]
    lane_width: float = 3.2
    scale: float = 3.0
    margin: int = 10
    header: int = 16

    @cached_property  # every pixel conversion needs it: compute once per renderer
    def bounds(self) -> tuple[float, float, float, float]:
        pts = np.array([p for shape in self.lane_shapes for p in shape])
        half = self.lane_width / 2
        return pts[:, 0].min() - half, pts[:, 1].min() - half, pts[:, 0].max() + half, pts[:, 1].max() + half

    @property
    def size(self) -> tuple[int, int]:
        x0, y0, x1, y1 = self.bounds
        return (int(np.ceil((x1 - x0) * self.scale)) + 2 * self.margin,
                int(np.ceil((y1 - y0) * self.scale)) + 2 * self.margin + self.header)

    def to_pixels(self, x: float, y: float) -> tuple[float, float]:
        x0, _, _, y1 = self.bounds
        return (x - x0) * self.scale + self.margin, (y1 - y) * self.scale + self.margin + self.header

    def frame(self, vehicles: Sequence[tuple[float, float, float, tuple[int, int, int]]],
              crashes: Sequence[tuple[float, float]] = (), text: str = "") -> np.ndarray:
        """``vehicles``: (front x, centre y, length, colour) heading along +x; ``crashes``: (x, y).

        Returns an ``(height, width, 3)`` uint8 array.
        """
        from PIL import Image, ImageDraw

        image = Image.new("RGB", self.size, _BACKGROUND)
        draw = ImageDraw.Draw(image)
        road = max(int(round(self.lane_width * self.scale)), 1)
        for shape in self.lane_shapes:
            draw.line([self.to_pixels(*p) for p in shape], fill=_ROAD, width=road + 1)
        for shape in self.lane_shapes:  # a thin centre line per lane reads as the lane dividers' midpoints
            draw.line([self.to_pixels(*p) for p in shape], fill=_MARKING, width=1)
        half = 0.9  # half a car's width in metres
        for x, y, length, colour in vehicles:
            (a, b), (c, d) = self.to_pixels(x - length, y + half), self.to_pixels(x, y - half)
            draw.rectangle([a, b, c, d], fill=colour, outline=(20, 20, 20))
        r = 2.5 * self.scale
        for x, y in crashes:
            px, py = self.to_pixels(x, y)
            draw.line([px - r, py - r, px + r, py + r], fill=_CRASH, width=2)
            draw.line([px - r, py + r, px + r, py - r], fill=_CRASH, width=2)
        if text:
            draw.text((self.margin, 2), text, fill=(20, 20, 20))
        return np.asarray(image, dtype=np.uint8)
