"""The recipes that ship with gitsr, found by name: ``gitsr fit --config gitsr``.

``defaults.yaml`` holds what every recipe shares; ``gitsr fit`` reads it before the recipe.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["FOLDER", "DEFAULTS", "names", "resolve"]

FOLDER = Path(__file__).resolve().parent
DEFAULTS = FOLDER / "defaults.yaml"


def names() -> list[str]:
    """The shipped recipes' names."""
    return sorted(p.stem for p in FOLDER.glob("*.yaml") if p.stem != "defaults")


def resolve(recipe: str) -> str:
    """A recipe's file: an existing path as it is, else a shipped recipe of that name (``gitsr``,
    ``gitsr.yaml``); anything else is returned unchanged, for the caller to report."""
    if Path(recipe).is_file():
        return recipe
    shipped = FOLDER / (recipe if recipe.endswith((".yaml", ".yml")) else f"{recipe}.yaml")
    if "/" not in recipe and shipped.is_file():
        return str(shipped)
    return recipe
