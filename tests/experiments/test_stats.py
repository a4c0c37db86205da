"""The report's statistics on synthetic data with known answers."""

import numpy as np
import pytest

from gitsr.experiments.stats import (bootstrap_ci, hedges_g, hedges_g_ci, holm, iqm, probability_of_improvement,
                                     stratified_bootstrap_ci, welch)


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
    from gitsr.experiments.report import statistics_tables

    def method(success, collisions, n_seeds=3, n_episodes=10):
        return [{"seed": k, "eval": {"success_rate": success + 0.01 * k, "collisions": collisions, "return": 100.0},
                 "episodes": {"success_rate": [success] * n_episodes, "collisions": [collisions] * n_episodes,
                              "return": [100.0] * n_episodes}} for k in range(n_seeds)]

    table = statistics_tables({"good": method(0.9, 0.1), "bad": method(0.2, 2.0), "same": method(0.2, 2.0)},
                               comparisons=[("good", "bad"), ("same", "bad")])
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line for line in table.splitlines() if " vs " in line}
    assert rows[("good vs bad", "success rate")].rstrip().endswith("| 1.00 | * |")
    assert rows[("good vs bad", "collisions / episode")].rstrip().endswith("| 1.00 | * |")  # fewer is better
    assert rows[("same vs bad", "success rate")].rstrip().endswith("| 0.50 |  |")  # a tie: not significant
    # every episode of every seed is 0.9: the IQM and its CI are 0.9
    assert "good | success rate | 0.910 [0.900, 0.920] | 0.900 [0.900, 0.900] |" in table


def test_the_report_compares_speed_when_the_trials_have_it():
    from gitsr.experiments.report import statistics_tables

    def method(speed):
        return [{"seed": k, "eval": {"success_rate": 0.5, "collisions": 1.0, "mean_speed": speed + 0.1 * k,
                                     "return": 100.0},
                 "episodes": {"success_rate": [0.5] * 5, "collisions": [1.0] * 5, "mean_speed": [speed + 0.1 * k] * 5,
                              "return": [100.0] * 5}} for k in range(3)]

    table = statistics_tables({"fast": method(20.0), "slow": method(10.0)}, comparisons=[("fast", "slow")])
    row = next(line for line in table.splitlines() if line.startswith("| fast vs slow | mean CAV speed"))
    assert row.endswith("| 1.00 | * |")  # every fast result beats every slow one, and significantly


def test_holm_adjusts_step_down_and_keeps_the_order_given():
    # sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> 0.06 (never below the one before)
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([0.02]) == pytest.approx([0.02])  # one test: unchanged
    for bad in ([float("nan")], [1.5], [-0.1]):
        with pytest.raises(ValueError, match="p-values"):
            holm(bad)


def test_holm_keeps_the_family_wise_error_rate_under_the_null():
    """20 tests of two samples from one distribution, 400 times: the raw p finds some false difference in most
    families, the Holm-adjusted p in about 5% of them at most."""
    rng = np.random.default_rng(3)
    raw = adjusted = 0
    for _ in range(400):
        ps = [welch(rng.normal(size=5), rng.normal(size=5))[1] for _ in range(20)]
        raw += min(ps) < 0.05
        adjusted += min(holm(ps)) < 0.05
    assert raw / 400 > 0.5 and adjusted / 400 <= 0.08


def test_hedges_g_matches_the_formula_and_its_ci_covers_it():
    # pooled sd 1, difference -3, correction 1 - 3 / (4 * 6 - 9) = 0.8
    assert hedges_g([1, 2, 3], [4, 5, 6]) == pytest.approx(-2.4)
    assert hedges_g([4, 5, 6], [1, 2, 3]) == pytest.approx(2.4)
    assert hedges_g([1, 1], [1, 1]) == 0.0 and hedges_g([2, 2], [1, 1]) == np.inf
    low, high = hedges_g_ci([1, 2, 3, 4], [4, 5, 6, 7])
    assert low < hedges_g([1, 2, 3, 4], [4, 5, 6, 7]) < high < 0
    with pytest.raises(ValueError, match="at least 2"):
        hedges_g([1.0], [1.0, 2.0])


def test_hedges_g_of_constant_samples_does_not_divide_by_rounding_noise():
    # np.var([0.1] * 3) is 2e-34, not 0: dividing by it gave a g of -3e15 for two constant samples
    assert np.var([0.1] * 3) > 0
    assert hedges_g([0.1] * 3, [0.2] * 3) == -np.inf and hedges_g([0.2] * 3, [0.1] * 3) == np.inf
    assert hedges_g([0.1] * 3, [0.3 / 3] * 3) == 0.0  # equal up to rounding
    assert welch([0.1] * 3, [0.3 / 3] * 3) == (0.0, 1.0) and welch([0.1] * 3, [0.2] * 3) == (-np.inf, 0.0)
    # three seeds a side: about 1 resample in 81 is constant on both sides; every end is +-inf or a real size
    for a, b in (([0.01, 0.02, 0.02], [0.1, 0.1, 0.11]), ([0.1, 0.1, 0.2], [0.2, 0.3, 0.3])):
        for end in hedges_g_ci(a, b, n_resamples=20_000):
            assert np.isinf(end) or abs(end) < 1e3


def test_the_seed_x_episode_bootstrap_keeps_the_spread_between_seeds():
    # every seed scores the same on each episode: only the episodes vary
    same = np.tile([0.0, 1.0, 0.5, 1.0], (3, 1))
    low, high = stratified_bootstrap_ci(same)
    assert low < 0.625 < high and stratified_bootstrap_ci(np.full((3, 4), 0.7)) == pytest.approx((0.7, 0.7))
    # seeds differ by a constant offset (0, 1, 2) on 50 identical episodes: the interval is that of a mean of 3
    # seeds resampled, nearly the whole range between them (resampling each episode's seed on its own would give
    # about [0.87, 1.13])
    offsets = np.array([[0.0], [1.0], [2.0]]) + np.zeros((3, 50))
    low, high = stratified_bootstrap_ci(offsets)
    assert low <= 0.34 and high >= 1.66
    rng = np.random.default_rng(0)
    covered = 0
    for k in range(100):  # seed effects N(0, 1) and episode effects N(0, 1) around 2, 8 seeds x 40 episodes
        scores = 2.0 + rng.normal(size=(8, 1)) + rng.normal(size=(1, 40)) + 0.3 * rng.normal(size=(8, 40))
        low, high = stratified_bootstrap_ci(scores, n_resamples=500, seed=k)
        covered += low <= 2.0 <= high
    assert 0.75 <= covered / 100 <= 1.0  # percentile intervals of few seeds cover a little less than 95%
    with pytest.raises(ValueError, match="runs x episodes"):
        stratified_bootstrap_ci([1.0, 2.0])
    with pytest.raises(ValueError, match="'mean' or 'iqm'"):
        stratified_bootstrap_ci(same, "median")


def test_the_report_marks_only_what_survives_holm():
    """Two pairs that differ a little (raw p just below 0.05) and one that differs a lot: over the table's tests only
    the large difference stays significant after Holm."""
    from gitsr.experiments.report import statistics_tables

    def method(values):
        return [{"seed": k, "eval": {"success_rate": v, "collisions": 0.0, "return": 1.0},
                 "episodes": {"success_rate": [v] * 4, "collisions": [0.0] * 4, "return": [1.0] * 4}}
                for k, v in enumerate(values)]

    table = statistics_tables({"base": method([0.50, 0.52, 0.54, 0.56]), "near": method([0.5475, 0.5675, 0.5875, 0.6075]),
                                "far": method([0.90, 0.91, 0.92, 0.93])}, comparisons=[("near", "base"), ("far", "base")])
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): [c.strip() for c in line.split("|")[1:-1]]
            for line in table.splitlines() if " vs " in line}
    near, far = rows[("near vs base", "success rate")], rows[("far vs base", "success rate")]
    assert float(near[2]) < 0.05 <= float(near[3]) and near[6] == ""  # raw significant, adjusted not
    assert float(far[3]) < 0.05 and far[6] == "*"
    assert float(far[4].split()[0]) > 0  # far is higher: a positive effect size
    assert "Holm-Bonferroni over the 6 tests" in table


def test_a_p_that_is_not_a_number_is_shown_and_left_out_of_the_family():
    from gitsr.experiments.report import statistics_tables

    def method(values):
        return [{"seed": k, "eval": {"success_rate": v, "collisions": 0.0, "return": 1.0},
                 "episodes": {"success_rate": [v], "collisions": [0.0], "return": [1.0]}} for k, v in enumerate(values)]

    table = statistics_tables({"a": method([0.5, float("nan"), 0.7]), "b": method([0.1, 0.2, 0.3])},
                               comparisons=[("a", "b")])
    row = next(line for line in table.splitlines() if line.startswith("| a vs b | success rate"))
    assert "| nan | n/a |" in row
    assert "Holm-Bonferroni over the 2 tests" in table  # collisions and return; not the NaN one


def test_welch_power_has_the_textbook_sample_sizes_and_matches_a_simulation():
    from scipy.stats import ttest_ind

    from gitsr.experiments.stats import seeds_for_power, welch_power

    # equal spreads and sizes: Student's test's exact power; d = 1 needs 17 a side and d = 0.5 64 (Cohen, 1988)
    assert seeds_for_power(1.0, 1.0, 1.0) == 17 and seeds_for_power(1.0, 2.0, 2.0) == 64
    assert welch_power(1.0, 1.0, 1.0, 16, 16) < 0.8 <= welch_power(1.0, 1.0, 1.0, 17, 17)
    assert welch_power(0.0, 1.0, 1.0, 5, 5) == pytest.approx(0.05)  # no difference: found at the level's rate
    assert seeds_for_power(0.0, 1.0, 1.0) is None and seeds_for_power(10.0, 1.0, 1.0) == 2
    assert seeds_for_power(1.0, 1.0, 1.0, alpha=0.05 / 24) > seeds_for_power(1.0, 1.0, 1.0)  # a stricter level
    assert welch_power(1.0, 1.0, 1.0, 5000, 5000) == 1.0  # far in the tail, where scipy's noncentral t fails
    # unequal spreads: the rejection rate of scipy's Welch test on simulated samples
    rng, n, runs = np.random.default_rng(0), 10, 2000
    rate = np.mean([ttest_ind(rng.normal(1.2, 1.0, n), rng.normal(0.0, 1.5, n), equal_var=False).pvalue < 0.05
                    for _ in range(runs)])
    assert rate == pytest.approx(welch_power(1.2, 1.0, 1.5, n, n), abs=0.03)
    with pytest.raises(ValueError, match="at least 2 values"):
        welch_power(1.0, 1.0, 1.0, 1, 5)
    with pytest.raises(ValueError, match="finite"):
        welch_power(float("nan"), 1.0, 1.0, 5, 5)
