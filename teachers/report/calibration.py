"""Do the mode scores mean anything: reliability bins and the expected calibration error.

Pure functions from arrays to arrays, on top of the scoring kernel
(:mod:`teachers.metrics.scoring`, which picks each scenario's best mode). Shapes: ``S``
scenarios, ``K`` modes. ``probs [S, K]`` are a model's mode probabilities (non-negative, rows
summing to 1); ``mode_valid [S, K]`` marks real modes (teacher targets may fill fewer than J
slots: a padded slot has probability 0 and is left out of every statistic here).

The reliability diagram bins every (scenario, mode) pair by its predicted probability and, per
bin, compares the mean probability with how often that mode is the best one: a calibrated
model lies on the diagonal.
"""

from __future__ import annotations

import numpy as np

from teachers.errors import MetricInputError
from teachers.metrics.scoring import check_mode_valid

__all__ = ["expected_calibration_error", "reliability_table"]


def reliability_table(probs: np.ndarray, best: np.ndarray, num_bins: int = 10,
                      mode_valid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Reliability bins of predicted mode probability against being the best mode.

    Every valid (scenario, mode) pair falls into one of ``num_bins`` equal-width bins of
    ``[0, 1]`` (the last bin is closed: p = 1 goes there).

    Args:
        probs: ``[S, K]`` mode probabilities.
        best: ``[S]`` index of each scenario's best mode
            (:func:`teachers.metrics.scoring.best_mode`).
        num_bins: ``B``, at least 1.
        mode_valid: ``[S, K]`` bool real modes, or None (all).

    Returns:
        ``lower``, ``upper`` ``[B]`` bin edges; ``count`` ``[B]`` int64 pairs per bin;
        ``mean_prob`` ``[B]`` their mean probability and ``hit_rate`` ``[B]`` the fraction of
        them that are their scenario's best mode (both NaN in an empty bin).
    """
    if num_bins < 1:
        raise MetricInputError(f"num_bins: expected >= 1, got {num_bins}")
    probs = np.asarray(probs, np.float64)
    valid = check_mode_valid(mode_valid, *probs.shape)
    best = np.asarray(best, np.int64)
    if best.shape != (probs.shape[0],):
        raise MetricInputError(f"best {best.shape}: expected [S={probs.shape[0]}]")
    hit = np.arange(probs.shape[1])[None, :] == best[:, None]
    p, h = probs[valid], hit[valid].astype(np.float64)
    index = np.minimum((p * num_bins).astype(np.int64), num_bins - 1)
    count = np.bincount(index, minlength=num_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_prob = np.bincount(index, weights=p, minlength=num_bins) / count
        hit_rate = np.bincount(index, weights=h, minlength=num_bins) / count
    edges = np.linspace(0.0, 1.0, num_bins + 1)
    return {"lower": edges[:-1], "upper": edges[1:], "count": count.astype(np.int64),
            "mean_prob": mean_prob, "hit_rate": hit_rate}


def expected_calibration_error(table: dict[str, np.ndarray]) -> float:
    """``sum_b (count_b / N) |mean_prob_b - hit_rate_b|`` of a :func:`reliability_table`."""
    count = table["count"]
    used = count > 0
    if not used.any():
        return float("nan")
    gap = np.abs(table["mean_prob"][used] - table["hit_rate"][used])
    return float((count[used] * gap).sum() / count[used].sum())
