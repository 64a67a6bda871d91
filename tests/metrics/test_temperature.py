"""Score temperature: hand-worked tempering and fits, and the properties tempering keeps."""

from __future__ import annotations

import numpy as np
import pytest

from teachers.errors import MetricInputError
from teachers.metrics.scoring import top_k_modes
from teachers.metrics.temperature import fit_score_temperature, temper_probs


@pytest.mark.parametrize(("probs", "temperature", "expected"), [
    # T = 1: unchanged
    ([[0.5, 0.25, 0.25]], 1.0, [[0.5, 0.25, 0.25]]),
    # T = 1/2 squares: [0.25, 0.0625, 0.0625] / 0.375
    ([[0.5, 0.25, 0.25]], 0.5, [[2 / 3, 1 / 6, 1 / 6]]),
    # T = 2 takes square roots: [0.8, 0.4] / 1.2 (sqrt 0.64, sqrt 0.16)
    ([[0.64, 0.16, 0.2]], 2.0, [[0.8 / (1.2 + 0.2 ** 0.5), 0.4 / (1.2 + 0.2 ** 0.5),
                                 0.2 ** 0.5 / (1.2 + 0.2 ** 0.5)]]),
    # a padded mode (probability 0) stays 0: [0.36, 0.16, 0] / 0.52
    ([[0.6, 0.4, 0.0]], 0.5, [[0.36 / 0.52, 0.16 / 0.52, 0.0]]),
    # tiny T with probabilities that would underflow as plain powers: the top mode takes all
    ([[0.4, 0.35, 0.25]], 1e-3, [[1.0, 0.0, 0.0]]),
])
def test_temper_probs_hand_cases(probs, temperature, expected):
    np.testing.assert_allclose(temper_probs(np.array(probs), temperature), expected, atol=1e-12)


def test_tempering_keeps_rank_and_flattens_monotonically():
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(6), size=200)
    entropies = []
    for temperature in (0.2, 0.5, 1.0, 2.0, 5.0):
        tempered = temper_probs(probs, temperature)
        np.testing.assert_allclose(tempered.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_array_equal(top_k_modes(tempered, 6), top_k_modes(probs, 6))
        entropies.append(float(-(tempered * np.log(tempered)).sum(axis=1).mean()))
    assert np.all(np.diff(entropies) > 0)


def _two_mode_windows(best_modes: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows of one step whose modes end at x = 0 m and x = 10 m, probabilities 0.8 / 0.2,
    and whose ground truth ends on mode ``best_modes[i]``."""
    num = len(best_modes)
    pred = np.zeros((num, 2, 1, 2))
    pred[:, 1, 0, 0] = 10.0
    gt = np.zeros((num, 1, 2))
    gt[:, 0, 0] = 10.0 * np.asarray(best_modes, np.float64)
    return pred, gt, np.tile([0.8, 0.2], (num, 1))


def test_fit_hand_case_interior_optimum():
    # two windows end on the likely mode, one on the other: the mean penalty
    # (2 (1 - q)^2 + q^2) / 3 is lowest at q = 2/3, and 0.8^a / (0.8^a + 0.2^a) = 2/3 at
    # 4^a = 2, a = 1/T = 1/2: T = 2, penalty 2/9; at T = 1 (q = 0.8) it is 0.72 / 3 = 0.24
    pred, gt, probs = _two_mode_windows([0, 0, 1])
    fit = fit_score_temperature(pred, gt, probs, top_k=2, grid=np.array([0.5, 1.0, 2.0, 4.0]))
    assert fit.temperature == 2.0
    assert fit.penalty_before == pytest.approx(0.24)
    assert fit.penalty_after == pytest.approx(2 / 9)
    np.testing.assert_array_equal(fit.grid, [0.5, 1.0, 2.0, 4.0])
    assert fit.penalty[1] == pytest.approx(0.24)


@pytest.mark.parametrize(("best_modes", "expected"), [
    ([0, 0, 0], 0.5),   # the likely mode is always right: sharpen as far as the grid goes
    ([1, 1, 1], 4.0),   # always wrong: flatten as far as it goes
])
def test_fit_hand_case_grid_ends(best_modes, expected):
    pred, gt, probs = _two_mode_windows(best_modes)
    fit = fit_score_temperature(pred, gt, probs, top_k=2, grid=np.array([0.5, 1.0, 2.0, 4.0]))
    assert fit.temperature == expected
    assert fit.penalty_after < fit.penalty_before


def test_fit_never_worse_than_t1_when_the_grid_holds_it():
    rng = np.random.default_rng(1)
    pred = rng.normal(size=(50, 6, 5, 2))
    gt = rng.normal(size=(50, 5, 2))
    probs = rng.dirichlet(np.ones(6), size=50)
    fit = fit_score_temperature(pred, gt, probs, grid=np.array([0.3, 1.0, 3.0]))
    assert fit.penalty_after <= fit.penalty_before


@pytest.mark.parametrize("temperature", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_temperature_is_named(temperature):
    with pytest.raises(MetricInputError, match="temperature"):
        temper_probs(np.array([[0.5, 0.5]]), temperature)


def test_bad_grid_and_empty_split_are_named():
    pred, gt, probs = _two_mode_windows([0])
    with pytest.raises(MetricInputError, match="grid"):
        fit_score_temperature(pred, gt, probs, top_k=2, grid=np.array([1.0, 0.0]))
    with pytest.raises(MetricInputError, match="no scenarios"):
        fit_score_temperature(pred[:0], gt[:0], probs[:0], top_k=2)
    with pytest.raises(MetricInputError, match="probs"):
        temper_probs(np.array([0.5, 0.5]), 1.0)


def test_default_grid_holds_one_and_spans_0_01_to_100():
    from teachers.metrics.temperature import TEMPERATURE_GRID
    assert 1.0 in TEMPERATURE_GRID
    assert TEMPERATURE_GRID[0] == pytest.approx(0.01) and TEMPERATURE_GRID[-1] == pytest.approx(100)
    assert np.all(np.diff(np.log(TEMPERATURE_GRID)) == pytest.approx(np.log(100) / 60))
