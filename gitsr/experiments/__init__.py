"""Experiments: recipe x seed grids on Ray, and their reports (tables and figures)."""

from gitsr.experiments.grid import ExperimentConfig, Trial, run_experiment

__all__ = ["ExperimentConfig", "Trial", "run_experiment"]
