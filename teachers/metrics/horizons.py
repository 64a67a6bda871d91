"""minADE / minFDE / miss rate at several horizons of one prediction (the WOMD 3, 5, 8 s).

Shapes as in :mod:`teachers.metrics.displacement`: ``S`` scenarios, ``K`` modes, ``T`` future
steps, xy in metres. A horizon of ``h`` steps scores the first ``h`` predicted and ground-truth
steps, with every rule of :func:`~teachers.metrics.displacement.summarize` (top-k by
probability, minADE of the minimum-FDE mode, scenarios whose step ``h`` is masked excluded at
that horizon only).

The miss rate here is the displacement rule, ``minFDE > miss_threshold_m`` (one threshold per
horizon allowed); the WOMD leaderboard's own miss rate uses lateral/longitudinal thresholds in
the agent's frame scaled by its speed, and its primary metric is mAP, neither of which is
computed here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from teachers.errors import MetricInputError
from teachers.metrics.displacement import ARGOVERSE_MISS_THRESHOLD_M, check_trajectories, summarize

__all__ = ["WOMD_HORIZONS_S", "horizon_caption", "horizon_fields", "horizon_label",
           "horizon_steps", "metrics_at_horizons"]

#: The horizons the Waymo Open Motion benchmark reports, seconds.
WOMD_HORIZONS_S: tuple[float, ...] = (3.0, 5.0, 8.0)


def horizon_steps(horizons_s: Sequence[float], sample_rate_hz: float) -> tuple[int, ...]:
    """Steps of each horizon: ``round(h * rate)`` (3 s at 10 Hz -> 30).

    Raises:
        MetricInputError: A horizon or the rate is not positive, or a horizon is not a whole
            number of steps (within 1e-6).
    """
    if not sample_rate_hz > 0:
        raise MetricInputError(f"sample_rate_hz: expected > 0, got {sample_rate_hz}")
    steps = []
    for horizon in horizons_s:
        exact = horizon * sample_rate_hz
        if not horizon > 0 or abs(exact - round(exact)) > 1e-6:
            raise MetricInputError(f"horizon {horizon} s: expected > 0 and a whole number of "
                                   f"steps at {sample_rate_hz:g} Hz, got {exact:g} steps")
        steps.append(int(round(exact)))
    return tuple(steps)


def horizon_label(steps: int, sample_rate_hz: float) -> str:
    """Suffix of a horizon's metric names: ``"3s"`` for 30 steps at 10 Hz."""
    return f"{steps / sample_rate_hz:g}s"


def horizon_caption(steps: int, sample_rate_hz: float) -> str:
    """A horizon for people: ``"3 s (30 steps at 10 Hz)"``; the metric keys keep ``@3s``."""
    return f"{steps / sample_rate_hz:g} s ({steps} steps at {sample_rate_hz:g} Hz)"


def horizon_fields(steps_by_row: Mapping[str, int], sample_rate_hz: float
                   ) -> dict[str, Any]:
    """The horizon a report's whole-future metrics (``min_fde_6`` ...) are at, in seconds.

    Args:
        steps_by_row: Row name -> T, the steps its predictions cover.
        sample_rate_hz: The scenarios' rate.

    Returns:
        ``sample_rate_hz``, ``horizon_steps`` and ``horizon_s`` (T / rate): one number each
        where every row has the same T, else ``{row: value}``; empty for no row. 30 steps at
        10 Hz -> 3 s.

    Raises:
        MetricInputError: The rate is not positive.
    """
    if not sample_rate_hz > 0:
        raise MetricInputError(f"sample_rate_hz: expected > 0, got {sample_rate_hz}")
    if not steps_by_row:
        return {}
    seconds = {row: round(t / sample_rate_hz, 9) for row, t in steps_by_row.items()}
    if len(set(steps_by_row.values())) == 1:
        row = next(iter(steps_by_row))
        return {"sample_rate_hz": float(sample_rate_hz), "horizon_steps": steps_by_row[row],
                "horizon_s": seconds[row]}
    return {"sample_rate_hz": float(sample_rate_hz), "horizon_steps": dict(steps_by_row),
            "horizon_s": seconds}


def metrics_at_horizons(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None,
    valid_mask: np.ndarray | None,
    steps: Sequence[int],
    *,
    sample_rate_hz: float = 10.0,
    top_ks: Sequence[int] = (1, 6),
    miss_threshold_m: float | Sequence[float] = ARGOVERSE_MISS_THRESHOLD_M,
) -> dict[str, float]:
    """The :func:`~teachers.metrics.displacement.summarize` metrics at each horizon.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities, or None (modes in their given order).
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None (all valid).
        steps: Horizons in steps, each in ``1 .. T`` (see :func:`horizon_steps`).
        sample_rate_hz: Names the horizons in seconds.
        top_ks: The ``k`` values to report.
        miss_threshold_m: Miss threshold, metres: one for all horizons or one per horizon.

    Returns:
        ``{name}@{h}s`` for every metric of ``summarize`` (``min_ade_6@3s``, ``mr_6@8s``,
        ``num_scenarios@5s``, ...), metres for ADE/FDE, a fraction for MR.

    Raises:
        MetricInputError: On bad inputs, a horizon outside ``1 .. T``, a threshold count that
            is neither 1 nor ``len(steps)``, or a horizon at which no scenario is valid.
    """
    pred, gt = check_trajectories(pred_xy, gt_xy)
    num_steps = pred.shape[2]
    thresholds = ([float(miss_threshold_m)] * len(steps)
                  if isinstance(miss_threshold_m, int | float)
                  else [float(t) for t in miss_threshold_m])
    if len(thresholds) != len(steps):
        raise MetricInputError(f"miss_threshold_m: expected 1 or {len(steps)} thresholds (one "
                               f"per horizon), got {len(thresholds)}")
    mask = None if valid_mask is None else np.asarray(valid_mask)
    out: dict[str, float] = {}
    for horizon, threshold in zip(steps, thresholds, strict=True):
        if isinstance(horizon, bool) or not 1 <= int(horizon) <= num_steps:
            raise MetricInputError(f"horizon {horizon} steps: expected 1 <= h <= T = "
                                   f"{num_steps}")
        h = int(horizon)
        metrics = summarize(pred[:, :, :h], gt[:, :h], probs,
                            None if mask is None else mask[:, :h], top_ks=top_ks,
                            miss_threshold_m=threshold)
        label = horizon_label(h, sample_rate_hz)
        out.update({f"{name}@{label}": value for name, value in metrics.items()})
    return out
