"""Score temperature: sharpen or flatten a model's mode probabilities, fitted on val.

A forecaster trained with soft (softmin) score targets can rank its modes well and still
spread its probability too evenly, and brier-minFDE6 charges ``(1 - p_best)^2`` for that.
Tempering ``p_k ∝ p_k^(1/T)`` (the logits divided by ``T``) keeps every mode's rank, so the
top-``k`` set, the best mode, minADE/minFDE and MR are unchanged; only the probabilities and
so the brier term move. ``T < 1`` sharpens, ``T > 1`` flattens.

:func:`fit_score_temperature` picks the ``T`` of a grid that minimises the mean brier term on
one split (val); the caller applies it to another (test) with :func:`temper_probs`. Pure
functions from arrays to arrays. Shapes: ``S`` scenarios, ``K`` modes, ``T`` steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teachers.errors import MetricInputError
from teachers.metrics.displacement import fde
from teachers.metrics.scoring import best_mode, brier_terms, check_probs, top_k_modes

__all__ = ["TEMPERATURE_GRID", "TemperatureFit", "fit_score_temperature", "temper_probs"]

#: The temperatures tried by default: 121 log-spaced values from 0.01 to 100 (ratio 1.08),
#: 1 among them exactly, so that a fit is never worse than no tempering on its own split.
#: (On NGSIM val, models trained with temporal consistency fit 0.05-0.1.)
TEMPERATURE_GRID = np.exp(np.arange(-60, 61) * (np.log(100.0) / 60))


def temper_probs(probs: np.ndarray, temperature: float) -> np.ndarray:
    """``probs`` raised to ``1 / temperature`` and renormalised per scenario.

    Args:
        probs: ``[S, K]`` mode probabilities (non-negative, rows summing to 1). A zero stays
            zero (a padded mode stays impossible).
        temperature: ``T > 0``; 1 returns the probabilities unchanged.

    Returns:
        ``[S, K]`` float64 probabilities in the same rank order, rows summing to 1.
    """
    if not np.isfinite(temperature) or temperature <= 0:
        raise MetricInputError(f"temperature: expected a finite value > 0, got {temperature}")
    prob = np.asarray(probs, np.float64)
    if prob.ndim != 2:
        raise MetricInputError(f"probs: expected shape [S, K], got {prob.shape}")
    return _tempered(_log_probs(check_probs(prob, *prob.shape)), temperature)


def _log_probs(prob: np.ndarray) -> np.ndarray:
    """``[S, K]`` log of checked probabilities, ``-inf`` where a probability is 0."""
    positive = prob > 0
    return np.where(positive, np.log(np.where(positive, prob, 1.0)), -np.inf)


def _tempered(log_p: np.ndarray, temperature: float) -> np.ndarray:
    """``[S, K]`` probabilities of ``exp(log_p / T)``, renormalised per row."""
    # shifted by each row's maximum, so that a small T cannot underflow every mode
    scaled = log_p / temperature
    scaled -= scaled.max(axis=1, keepdims=True)
    out = np.exp(scaled)
    return out / out.sum(axis=1, keepdims=True)


@dataclass(frozen=True)
class TemperatureFit:
    """The temperature a split picks, and what it does to that split's brier term.

    Attributes:
        temperature: The grid value of the lowest mean brier term (the smallest on ties).
        penalty_before: Mean ``(1 - p_best)^2`` at ``T = 1``, unitless.
        penalty_after: Mean ``(1 - p_best)^2`` at ``temperature``.
        grid: ``[G]`` the temperatures tried.
        penalty: ``[G]`` the mean brier term at each.
    """

    temperature: float
    penalty_before: float
    penalty_after: float
    grid: np.ndarray
    penalty: np.ndarray


def fit_score_temperature(pred_xy: np.ndarray, gt_xy: np.ndarray, probs: np.ndarray,
                          valid_mask: np.ndarray | None = None, top_k: int = 6,
                          grid: np.ndarray = TEMPERATURE_GRID) -> TemperatureFit:
    """The temperature of ``grid`` that minimises mean brier-minFDE at ``top_k`` on a split.

    The top-``top_k`` modes and the best of them (lowest FDE) do not depend on the temperature,
    so they are found once; each temperature changes only ``(1 - p_best)^2``.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities.
        valid_mask: ``[S, T]`` bool valid ground-truth steps (every final step valid), or None.
        top_k: Modes scored, as in brier-minFDE.
        grid: ``[G]`` temperatures to try, each > 0.

    Returns:
        The :class:`TemperatureFit`.

    Raises:
        MetricInputError: Bad shapes, no scenarios, or a temperature <= 0.
    """
    grid = np.asarray(grid, np.float64)
    if grid.ndim != 1 or grid.size == 0 or not np.all(np.isfinite(grid)) or np.any(grid <= 0):
        raise MetricInputError(f"grid: expected [G >= 1] temperatures > 0, got {grid}")
    error_m = fde(pred_xy, gt_xy, valid_mask)
    if error_m.shape[0] == 0:
        raise MetricInputError("fit_score_temperature: no scenarios to fit on")
    prob = check_probs(np.asarray(probs, np.float64), *error_m.shape)
    top = top_k_modes(prob, top_k)
    best = best_mode(error_m, top)
    log_p = _log_probs(prob)
    penalty = np.array([brier_terms(_tempered(log_p, t), top, best)[1].mean() for t in grid])
    index = int(np.argmin(penalty))
    before = float(brier_terms(prob, top, best)[1].mean())
    return TemperatureFit(float(grid[index]), before, float(penalty[index]), grid, penalty)
