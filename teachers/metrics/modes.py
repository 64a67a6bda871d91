"""How far apart a forecast's modes end: the spread that many-to-one matching collapses.

A forecaster whose six modes end on one point scores minFDE6 like its best single mode; the
spread tells the two apart. Per scenario: the mean over pairs of valid modes of the distance
between their end points, and its lateral part (the ``y`` difference in the agent frame, whose
``x`` axis is the focal heading at the last observed step).
"""

from __future__ import annotations

import numpy as np


def mode_spread_m(pred_xy_m: np.ndarray, mode_valid: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Mean pairwise end-point distance of the modes, and its lateral part, per scenario.

    Args:
        pred_xy_m: ``[S, K, T, 2]`` predicted trajectories in the agent frame, metres.
        mode_valid: ``[S, K]`` bool, the modes that count (None: all).

    Returns:
        ``spread_m`` and ``lateral_m``, both ``[S]`` float64: the mean over unordered pairs of
        valid modes of ``|end_i - end_j|`` and of ``|y_i - y_j|`` at the last step; NaN for a
        scenario with fewer than two valid modes.

    Raises:
        ValueError: ``pred_xy_m`` not ``[S, K, T, 2]`` or ``mode_valid`` not ``[S, K]``.
    """
    pred = np.asarray(pred_xy_m, np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"mode_spread_m: expected pred_xy_m [S, K, T, 2], got {pred.shape}")
    valid = np.ones(pred.shape[:2], bool) if mode_valid is None else \
        np.asarray(mode_valid, bool)
    if valid.shape != pred.shape[:2]:
        raise ValueError(f"mode_spread_m: mode_valid {valid.shape}, expected {pred.shape[:2]}")
    end = pred[:, :, -1]                                         # [S, K, 2]
    diff = end[:, :, None, :] - end[:, None, :, :]               # [S, K, K, 2]
    pair = valid[:, :, None] & valid[:, None, :]
    pair &= ~np.eye(pred.shape[1], dtype=bool)[None]
    count = pair.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.where(pair, np.hypot(diff[..., 0], diff[..., 1]), 0.0).sum(axis=(1, 2)) / count
        lateral = np.where(pair, np.abs(diff[..., 1]), 0.0).sum(axis=(1, 2)) / count
    few = count == 0
    return np.where(few, np.nan, spread), np.where(few, np.nan, lateral)


def mode_spread_summary(pred_xy_m: np.ndarray, mode_valid: np.ndarray | None = None
                        ) -> dict[str, float]:
    """Means over scenarios (with two or more valid modes) of :func:`mode_spread_m`.

    Returns:
        ``{"mode_spread_m": ..., "mode_spread_lateral_m": ...}`` (keys of
        :mod:`teachers.metrics.names`); empty where no scenario has two valid modes.
    """
    from teachers.metrics.names import MODE_SPREAD, MODE_SPREAD_LATERAL

    spread, lateral = mode_spread_m(pred_xy_m, mode_valid)
    keep = np.isfinite(spread)
    if not keep.any():
        return {}
    return {MODE_SPREAD: float(spread[keep].mean()),
            MODE_SPREAD_LATERAL: float(lateral[keep].mean())}
