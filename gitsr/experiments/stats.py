"""Statistics that can tell methods apart with few seeds (Agarwal et al., 2021, "rliable"), and keep many
claims at once honest (Holm, 1979)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "iqm", "welch", "probability_of_improvement", "holm", "hedges_g", "hedges_g_ci",
           "stratified_bootstrap_ci", "welch_power", "seeds_for_power"]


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


_ROUNDING = 1e-9  # relative: far above float64 rounding (1e-16), far below any spread of seeds' means


def _tiny(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """What counts as zero for a spread or a difference of ``x`` and ``y`` (last axis): rounding at their scale."""
    return _ROUNDING * np.maximum(np.abs(x).max(-1), np.abs(y).max(-1))


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Welch's two-sided t-test of equal means: ``(t, p)``; ``p`` is 1 where both samples are constant and equal."""
    from scipy.stats import ttest_ind

    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(x) < 2 or len(y) < 2:
        raise ValueError("Welch's test needs at least 2 values on each side")
    if len(x) == len(y) and np.array_equal(np.sort(x), np.sort(y)):
        return 0.0, 1.0  # the same values: nothing to tell apart (scipy would lose precision here)
    tiny = _tiny(x, y)
    if np.ptp(x) <= tiny and np.ptp(y) <= tiny:  # each constant (std can round to a tiny non-zero)
        return (0.0, 1.0) if abs(x[0] - y[0]) <= tiny else (float(np.sign(x[0] - y[0]) * np.inf), 0.0)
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
    # Three copies of 0.1 have a variance of 2e-34, not 0 (the mean rounds): spreads and differences below
    # rounding at the values' scale are zero, or a constant pair's g comes out as 3e15 instead of inf.
    tiny = _tiny(x, y)
    spread, differs = pooled > tiny, np.abs(diff) > tiny
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(spread, diff / np.where(spread, pooled, 1.0), np.where(differs, np.sign(diff) * np.inf, 0.0))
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


def welch_power(delta: float, sd_a: float, sd_b: float, n_a: int, n_b: int, alpha: float = 0.05) -> float:
    """Power of :func:`welch`'s two-sided test at level ``alpha`` to find a true difference of means ``delta``
    between samples of ``n_a`` and ``n_b`` values with standard deviations ``sd_a`` and ``sd_b``: the noncentral t
    distribution with the Welch-Satterthwaite degrees of freedom (with equal spreads and sizes, Student's test's
    exact power)."""
    from scipy.stats import nct
    from scipy.stats import t as student

    if n_a < 2 or n_b < 2:
        raise ValueError(f"Welch's test needs at least 2 values on each side, got {n_a} and {n_b}")
    if not (0.0 < alpha < 1.0) or not all(np.isfinite([delta, sd_a, sd_b])) or min(sd_a, sd_b) < 0:
        raise ValueError(f"need a finite delta, spreads >= 0 and 0 < alpha < 1, got {delta}, {sd_a}, {sd_b}, {alpha}")
    va, vb = sd_a ** 2 / n_a, sd_b ** 2 / n_b
    if va + vb == 0:
        return 1.0 if delta != 0 else alpha  # no spread: any difference is seen
    df = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    ncp, crit = abs(delta) / np.sqrt(va + vb), student.ppf(1.0 - alpha / 2.0, df)
    power = float(nct.sf(crit, df, ncp) + nct.cdf(-crit, df, ncp))
    if not np.isfinite(power):  # scipy's noncentral t fails far in its tail (a large df and ncp): the normal limit
        from scipy.stats import norm

        power = float(norm.sf(crit - ncp) + norm.cdf(-crit - ncp))
    return power


def seeds_for_power(delta: float, sd_a: float, sd_b: float, alpha: float = 0.05, power: float = 0.8,
                    most: int = 10_000) -> int | None:
    """The fewest seeds a side (at least 2) at which :func:`welch_power` reaches ``power``; ``None`` beyond
    ``most`` (e.g. no difference: ``delta == 0`` is found at rate ``alpha`` only)."""
    if not (0.0 < power < 1.0):
        raise ValueError(f"power must be in (0, 1), got {power}")

    def enough(n: int) -> bool:
        return welch_power(delta, sd_a, sd_b, n, n, alpha) >= power

    low, high = 1, 2  # not enough(low) (no test with one seed a side): double high until enough, then bisect
    while not enough(high):
        if high >= most:
            return None
        low, high = high, min(2 * high, most)
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if enough(mid) else (mid, high)
    return high
