"""The report's statistics on synthetic data with known answers."""

import numpy as np
import pytest

from gitsr.experiments.stats import bootstrap_ci, iqm, probability_of_improvement, welch


def test_bootstrap_ci_of_a_constant_is_that_constant_and_covers_a_known_mean():
    assert bootstrap_ci([0.7, 0.7, 0.7]) == pytest.approx((0.7, 0.7))
    rng = np.random.default_rng(1)
    covered = 0
    for k in range(200):  # 95% intervals of samples of 30 from N(2, 1): about 95% cover 2
        low, high = bootstrap_ci(rng.normal(2.0, 1.0, 30), n_resamples=2000, seed=k)
        covered += low <= 2.0 <= high
    assert 0.88 <= covered / 200 <= 0.99


def test_iqm_drops_the_outer_quarters():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # mean of 3..6
    assert iqm([-100, 1, 1, 1, 1, 1, 1, 100]) == 1.0  # outliers do not move it


def test_welch_matches_the_formula():
    a, b = [1.0, 2.0, 3.0, 4.0], [5.0, 6.5, 7.0, 8.0, 9.5]
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 5
    t, p = welch(a, b)
    assert t == pytest.approx((np.mean(a) - np.mean(b)) / np.sqrt(va + vb))
    assert 0.0 < p < 0.05  # the means differ at 0.05
    assert welch([0.5, 0.5], [0.5, 0.5]) == (0.0, 1.0)
    assert welch([1.0, 1.0], [0.0, 0.0])[1] == 0.0
    assert welch([1.0, 2.0, 3.0], [1.1, 2.1, 2.9])[1] > 0.5  # indistinguishable
    with pytest.raises(ValueError, match="at least 2"):
        welch([1.0], [1.0, 2.0])


def test_probability_of_improvement():
    assert probability_of_improvement([3, 4], [1, 2]) == 1.0
    assert probability_of_improvement([1, 2], [3, 4]) == 0.0
    assert probability_of_improvement([1, 2], [1, 2]) == 0.5
    assert probability_of_improvement([2], [1, 2, 3]) == 0.5


def test_the_report_marks_a_real_difference_and_not_a_tie():
    from gitsr.experiments.report import _statistics_tables

    def method(success, collisions, n_seeds=3, n_episodes=10):
        return [{"seed": k, "eval": {"success_rate": success + 0.01 * k, "collisions": collisions, "return": 100.0},
                 "episodes": {"success_rate": [success] * n_episodes, "collisions": [collisions] * n_episodes,
                              "return": [100.0] * n_episodes}} for k in range(n_seeds)]

    table = _statistics_tables({"good": method(0.9, 0.1), "bad": method(0.2, 2.0), "same": method(0.2, 2.0)},
                               comparisons=[("good", "bad"), ("same", "bad")])
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line for line in table.splitlines() if " vs " in line}
    assert rows[("good vs bad", "success rate")].rstrip().endswith("| 1.00 | * |")
    assert rows[("good vs bad", "collisions / episode")].rstrip().endswith("| 1.00 | * |")  # fewer is better
    assert rows[("same vs bad", "success rate")].rstrip().endswith("| 0.50 |  |")  # a tie: not significant
    assert "good | success rate | 0.910 [0.900, 0.920] | 0.900 |" in table


def test_the_report_compares_speed_when_the_trials_have_it():
    from gitsr.experiments.report import _statistics_tables

    def method(speed):
        return [{"seed": k, "eval": {"success_rate": 0.5, "collisions": 1.0, "mean_speed": speed + 0.1 * k,
                                     "return": 100.0},
                 "episodes": {"success_rate": [0.5] * 5, "collisions": [1.0] * 5, "mean_speed": [speed + 0.1 * k] * 5,
                              "return": [100.0] * 5}} for k in range(3)]

    table = _statistics_tables({"fast": method(20.0), "slow": method(10.0)}, comparisons=[("fast", "slow")])
    row = next(line for line in table.splitlines() if line.startswith("| fast vs slow | mean CAV speed"))
    assert row.endswith("| 1.00 | * |")  # every fast result beats every slow one, and significantly
