"""Statistics that can tell methods apart with few seeds (Agarwal et al., 2021, "rliable")."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "iqm", "welch", "probability_of_improvement"]


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_resamples: int = 10_000,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean of ``values`` (e.g. one mean per seed)."""
    x = np.asarray(values, np.float64)
    if x.size == 0:
        raise ValueError("no values")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, (n_resamples, x.size))].mean(1)
    alpha = (1.0 - level) / 2
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha))


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50% (the lowest and highest quarter dropped)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(values, np.float64), 0.25))


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Welch's two-sided t-test of equal means: ``(t, p)``; ``p`` is 1 where both samples are constant and equal."""
    from scipy.stats import ttest_ind

    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(x) < 2 or len(y) < 2:
        raise ValueError("Welch's test needs at least 2 values on each side")
    if len(x) == len(y) and np.array_equal(np.sort(x), np.sort(y)):
        return 0.0, 1.0  # the same values: nothing to tell apart (scipy would lose precision here)
    if np.ptp(x) == 0 and np.ptp(y) == 0:  # each constant (std can round to a tiny non-zero)
        return (0.0, 1.0) if x[0] == y[0] else (float(np.sign(x[0] - y[0]) * np.inf), 0.0)
    t, p = ttest_ind(x, y, equal_var=False)
    return float(t), float(p)


def probability_of_improvement(a: Sequence[float], b: Sequence[float]) -> float:
    """``P(X > Y) + P(X = Y) / 2`` for ``X`` from ``a`` and ``Y`` from ``b``, over every pair."""
    x, y = np.asarray(a, np.float64)[:, None], np.asarray(b, np.float64)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())
