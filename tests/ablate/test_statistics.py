"""Hand-worked cases of the study's statistics and verdict rules (teachers.ablate.statistics)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teachers.ablate.statistics import (
    NOT_MEASURED,
    change_with_p,
    claim_verdict,
    compare_runs,
    direction,
    format_p,
    improvement,
    judge_target,
    mean_difference,
    mean_std,
    metric_stats,
    paired_bootstrap_test,
    paired_windows_test,
    relative_change_pct,
    side_of,
    welch_p_from_stats,
    welch_test,
)


def _rows(*values: float) -> list[dict[str, dict[str, float]]]:
    return [{"metrics": {"m": v}} for v in values]


@pytest.mark.parametrize(("values", "expected"), [
    ((1.0, 2.0, 3.0), (2.0, 1.0, 3)),
    ((3.0, 5.0), (4.0, math.sqrt(2.0), 2)),
    ((4.0,), (4.0, 0.0, 1)),                  # one value: no spread
], ids=["three", "two", "one"])
def test_mean_std(values: tuple[float, ...], expected: tuple[float, float, int]) -> None:
    mean, std, count = mean_std(values)
    assert (mean, std, count) == (pytest.approx(expected[0]), pytest.approx(expected[1]),
                                  expected[2])


def test_mean_std_of_nothing_is_nan() -> None:
    mean, std, count = mean_std([])
    assert math.isnan(mean) and math.isnan(std) and count == 0


def test_metric_stats_skips_results_without_the_metric_and_reads_the_subset() -> None:
    results = [{"metrics": {"m": 1.0}, "intersection": {"m": 10.0}},
               {"metrics": {"m": 3.0}, "intersection": {}},
               {"metrics": {}}]
    assert metric_stats(results, "m") == (2.0, pytest.approx(math.sqrt(2.0)), 2)
    assert metric_stats(results, "m", "intersection") == (10.0, 0.0, 1)


@pytest.mark.parametrize(("value", "ref", "pct"), [
    (0.9, 1.0, -10.0), (1.5, 1.0, 50.0), (1.0, 0.0, math.nan), (math.nan, 1.0, math.nan),
], ids=["better", "worse", "zero-ref", "nan"])
def test_relative_change_pct(value: float, ref: float, pct: float) -> None:
    got = relative_change_pct(value, ref)
    assert math.isnan(got) if math.isnan(pct) else got == pytest.approx(pct)


@pytest.mark.parametrize(("value", "ref", "gain"), [
    (0.9, 1.0, 0.1), (1.2, 1.0, -0.2), (1.0, 0.0, math.nan), (1.0, math.nan, math.nan),
], ids=["better", "worse", "zero-ref", "nan"])
def test_improvement(value: float, ref: float, gain: float) -> None:
    got = improvement(value, ref)
    assert math.isnan(got) if math.isnan(gain) else got == pytest.approx(gain)


def test_mean_difference_hand_worked() -> None:
    new, ref = _rows(1.0, 2.0, 3.0), _rows(3.0, 5.0)  # mean 2, std 1; mean 4, std sqrt(2)
    diff, se = mean_difference(new, ref, "m")
    assert diff == pytest.approx(2.0)
    assert se == pytest.approx(math.sqrt(1 / 3 + 2 / 2))
    # A single reference run takes the given spread of its kind as its std.
    assert mean_difference(new, _rows(4.0), "m", ref_std=0.6)[1] == \
        pytest.approx(math.sqrt(1 / 3 + 0.36))
    assert mean_difference(new, _rows(4.0), "m")[1] == pytest.approx(math.sqrt(1 / 3))


@given(st.lists(st.floats(0.0, 100.0), min_size=1, max_size=6),
       st.lists(st.floats(0.0, 100.0), min_size=1, max_size=6))
def test_mean_difference_is_antisymmetric(a: list[float], b: list[float]) -> None:
    ab, se_ab = mean_difference(_rows(*a), _rows(*b), "m")
    ba, se_ba = mean_difference(_rows(*b), _rows(*a), "m")
    assert ab == pytest.approx(-ba, abs=1e-9)
    assert se_ab == pytest.approx(se_ba)


@pytest.mark.parametrize(("gain", "goal", "p", "word"), [
    (0.10, 0.05, 0.01, "**reproduces**"),
    (0.10, 0.05, 0.20, "**within noise** (p = 0.200)"),
    (0.02, 0.05, 0.01, "**does not reproduce**"),
    (0.10, 0.05, math.nan, "**met on the means, untested**"),
    (0.02, 0.05, math.nan, "**not met on the means, untested**"),
    (math.nan, 0.05, math.nan, NOT_MEASURED),
], ids=["met", "noise", "short", "single-met", "single-short", "missing"])
def test_judge_target_needs_p_below_005(gain: float, goal: float, p: float, word: str) -> None:
    assert word in judge_target(gain, goal, p)


@pytest.mark.parametrize(("new", "ref", "side"), [
    ((1.0, 2.0, 3.0), (3.0, 5.0), "within noise"),   # Welch p = 0.27
    ((1.0, 1.1, 0.9), (3.0, 3.2), "better"),          # p = 0.03
    ((3.0, 3.2), (1.0, 1.1, 0.9), "worse"),
    ((2.0,), (3.0,), "within noise"),                  # single runs: no test
    ((2.0, 2.0), (2.0, 2.0), "within noise"),          # no spread: no test
], ids=["noise", "better", "worse", "single", "equal"])
def test_a_claim_counts_only_with_p_below_005(
        new: tuple[float, ...], ref: tuple[float, ...], side: str) -> None:
    assert direction(_rows(*new), _rows(*ref), "m")[0] == side


@pytest.mark.parametrize(("a", "b"), [
    ((1.0, 2.0, 3.0), (3.0, 5.0)), ((1.0, 1.1, 0.9), (3.0, 3.2)),
    ((0.5, 0.7, 0.6, 0.9, 0.4), (0.8, 0.9, 1.1, 0.7, 1.0)),
])
def test_welch_matches_scipy(a: tuple[float, ...], b: tuple[float, ...]) -> None:
    from scipy import stats as sp

    p, dof = welch_test(a, b)
    assert p == pytest.approx(sp.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-9)
    va, vb = np.var(a, ddof=1) / len(a), np.var(b, ddof=1) / len(b)
    assert dof == pytest.approx((va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1)))
    assert welch_p_from_stats(np.mean(a), np.std(a, ddof=1), len(a), np.mean(b),
                              np.std(b, ddof=1), len(b)) == pytest.approx(p)


def test_welch_without_a_test() -> None:
    assert all(math.isnan(v) for v in welch_test([1.0], [2.0, 3.0]))
    assert all(math.isnan(v) for v in welch_test([1.0, 1.0], [2.0, 2.0]))


def test_paired_bootstrap_table() -> None:
    rng = np.random.default_rng(0)
    ref = rng.uniform(1, 3, 400)
    same, p_same = paired_bootstrap_test(ref, ref, resamples=2000)
    assert same == 0.0 and p_same == 1.0
    shifted, p_shift = paired_bootstrap_test(ref - 0.5, ref, resamples=2000)
    assert shifted == pytest.approx(0.5) and p_shift == pytest.approx(1 / 2001)
    noisy = ref + rng.normal(0, 1, 400)
    diff, p = paired_bootstrap_test(noisy, ref, resamples=2000, seed=3)
    assert p > 0.05 and diff == pytest.approx(float(np.mean(ref - noisy)))
    assert paired_bootstrap_test(noisy, ref, resamples=2000, seed=3) == (diff, p)  # seeded
    better = ref - 0.2 + rng.normal(0, 0.3, 400)
    assert paired_bootstrap_test(better, ref, resamples=2000)[1] < 0.01
    with pytest.raises(ValueError):
        paired_bootstrap_test(np.zeros(0), np.zeros(0))


@pytest.mark.parametrize(("p", "text"), [(0.0123, "p = 0.012"), (0.0004, "p < 0.001"),
                                         (math.nan, "no test")])
def test_format_p(p: float, text: str) -> None:
    assert format_p(p) == text


def test_direction_of_nothing_is_within_noise() -> None:
    assert direction([], _rows(1.0), "m")[0] == "within noise"


@pytest.mark.parametrize(("directions", "word"), [
    ({"minFDE6": "better", "minFDE1": "better"}, "**reproduces**"),
    ({"minFDE6": "better", "minFDE1": "within noise"}, "**partly** (better on minFDE6 only"),
    ({"minFDE6": "within noise", "minFDE1": "within noise"}, "**within noise**"),
    ({"minFDE6": "worse", "minFDE1": "within noise"}, "**does not reproduce** (worse on minFDE6)"),
    ({"minFDE6": "better", "minFDE1": "worse"},
     "**mixed** (better on minFDE6, worse on minFDE1)"),
    ({"minFDE6": "better"}, "**reproduces**"),
], ids=["all", "partly", "noise", "worse", "mixed", "one"])
def test_claim_verdict_table(directions: dict[str, str], word: str) -> None:
    assert claim_verdict(directions).startswith(word)


def _windowed(*rows: list[float]) -> list[dict[str, object]]:
    return [{"metrics": {"m": float(np.mean(r))}, "windows": {"m": list(r)}} for r in rows]


def test_paired_windows_test_averages_each_side_then_pairs() -> None:
    rng = np.random.default_rng(1)
    ref = rng.uniform(1, 2, 300)
    new = [list(ref - 0.3 + rng.normal(0, 0.05, 300)) for _ in range(3)]
    diff, p, windows = paired_windows_test(_windowed(*new), _windowed(list(ref)), "m",
                                           resamples=2000)
    assert windows == 300 and diff == pytest.approx(0.3, abs=0.02) and p < 0.01
    # No per-window errors on a side, or other windows: no paired test.
    assert paired_windows_test(_rows(1.0), _windowed(list(ref)), "m") is None
    assert paired_windows_test(_windowed(list(ref[:10])), _windowed(list(ref)), "m") is None


@pytest.mark.parametrize(("new", "ref", "test", "change"), [
    # two seeds a side: Welch
    ([{"metrics": {"m": 1.0}}, {"metrics": {"m": 1.2}}],
     [{"metrics": {"m": 2.0}}, {"metrics": {"m": 2.2}}], "Welch", -100 * 1.0 / 2.1),
    # one model on a side with per-window errors: paired bootstrap
    ([{"metrics": {"m": 1.0}, "windows": {"m": [1.0, 1.0]}}],
     [{"metrics": {"m": 2.0}, "windows": {"m": [2.0, 2.0]}}], "paired bootstrap", -50.0),
    # one model, no per-window errors: no test
    ([{"metrics": {"m": 1.0}}], [{"metrics": {"m": 2.0}}], "no test", -50.0),
])
def test_compare_runs_picks_its_test(new: list, ref: list, test: str, change: float) -> None:
    got_change, p, got_test, _ = compare_runs(new, ref, "m")
    assert got_test == test
    assert got_change == pytest.approx(change)
    assert math.isnan(p) == (test == "no test")


@pytest.mark.parametrize(("change", "p", "cell", "side"), [
    (-17.04, 0.0004, "-17.0% (p < 0.001)", "better"),
    (1.2, 0.31, "+1.2% (p = 0.310)", "within noise"),
    (5.0, 0.01, "+5.0% (p = 0.010)", "worse"),
    (5.0, math.nan, "+5.0%", "within noise"),
    (math.nan, 0.01, "—", "within noise"),
])
def test_change_cells_and_sides(change: float, p: float, cell: str, side: str) -> None:
    assert change_with_p(change, p) == cell
    assert side_of(change, p) == side
