"""Statistics that can tell methods apart with few seeds (Agarwal et al., 2021, "rliable"), and keep many
claims at once honest (Holm, 1979)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "iqm", "welch", "probability_of_improvement", "holm", "hedges_g", "hedges_g_ci",
           "stratified_bootstrap_ci"]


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


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values, in the order given: the ``k``-th smallest ``p`` (from 0) of ``m`` times
    ``m - k``, made non-decreasing along that order and capped at 1. Rejecting where the adjusted ``p`` is below
    ``alpha`` keeps the family-wise error rate at ``alpha`` over all ``m`` tests, under any dependence."""
    p = np.asarray(pvalues, np.float64)
    if p.ndim != 1 or not np.all(np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError(f"p-values must be a list of numbers in [0, 1], got {list(pvalues)}")
    m, adjusted, running = p.size, np.empty(p.size), 0.0
    for rank, i in enumerate(np.argsort(p, kind="stable")):
        running = max(running, (m - rank) * p[i])
        adjusted[i] = min(running, 1.0)
    return adjusted


def _hedges_g(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Hedges' g of the last axis of ``x`` against ``y`` (broadcast over the leading axes)."""
    nx, ny = x.shape[-1], y.shape[-1]
    pooled = np.sqrt(((nx - 1) * x.var(-1, ddof=1) + (ny - 1) * y.var(-1, ddof=1)) / (nx + ny - 2))
    diff = x.mean(-1) - y.mean(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(pooled > 0, diff / np.where(pooled > 0, pooled, 1.0), np.where(diff == 0, 0.0, np.sign(diff) * np.inf))
    return d * (1.0 - 3.0 / (4.0 * (nx + ny) - 9.0))  # the small-sample correction


def hedges_g(a: Sequence[float], b: Sequence[float]) -> float:
    """Hedges' g: the difference of the means over the pooled standard deviation, with the small-sample
    correction ``1 - 3 / (4 (n_a + n_b) - 9)``. Two constant samples: 0 if equal, else +-inf."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(x) < 2 or len(y) < 2:
        raise ValueError("an effect size needs at least 2 values on each side")
    return float(_hedges_g(x, y))


def hedges_g_ci(a: Sequence[float], b: Sequence[float], level: float = 0.95, n_resamples: int = 10_000,
                seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of :func:`hedges_g`, each sample resampled on its own. A resample that is
    constant on both sides gives +-inf (the interval's ends are resampled values, not interpolated)."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(x) < 2 or len(y) < 2:
        raise ValueError("an effect size needs at least 2 values on each side")
    rng = np.random.default_rng(seed)
    gs = _hedges_g(x[rng.integers(0, len(x), (n_resamples, len(x)))], y[rng.integers(0, len(y), (n_resamples, len(y)))])
    alpha = (1.0 - level) / 2
    return (float(np.quantile(gs, alpha, method="inverted_cdf")),
            float(np.quantile(gs, 1.0 - alpha, method="inverted_cdf")))


def stratified_bootstrap_ci(scores: Sequence[Sequence[float]] | np.ndarray, statistic: str = "mean",
                            level: float = 0.95, n_resamples: int = 2_000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of a statistic over a runs x episodes score matrix whose two factors are crossed: row
    ``r`` is training seed ``r``, column ``e`` the same evaluation episode (scenario) for every row. Each resample
    draws the rows (seeds) and, on its own, the columns (episodes) with replacement, and computes ``statistic``
    (``"mean"`` or ``"iqm"``) over the resampled matrix: the interval carries the spread between seeds and the spread
    between scenarios. rliable's stratified bootstrap resamples runs within each task of a suite; with one task its
    strata would be single scenarios, which would pull each seed's row apart and drop the between-seed spread.

    Args:
        scores: ``(runs, episodes)``.
    """
    x = np.asarray(scores, np.float64)
    if x.ndim != 2 or x.size == 0:
        raise ValueError(f"scores must be a non-empty runs x episodes matrix, got shape {x.shape}")
    if statistic not in ("mean", "iqm"):
        raise ValueError(f"statistic must be 'mean' or 'iqm', got {statistic!r}")
    rng = np.random.default_rng(seed)
    runs, episodes = x.shape
    rows = rng.integers(0, runs, (n_resamples, runs, 1))
    cols = rng.integers(0, episodes, (n_resamples, 1, episodes))
    flat = x[rows, cols].reshape(n_resamples, -1)
    if statistic == "mean":
        values = flat.mean(1)
    else:
        from scipy.stats import trim_mean

        values = trim_mean(flat, 0.25, axis=1)
    alpha = (1.0 - level) / 2
    return float(np.quantile(values, alpha)), float(np.quantile(values, 1.0 - alpha))
