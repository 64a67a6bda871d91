"""Displacement metrics: ADE, FDE, minADE/minFDE over the top-K modes, miss rate, brier-minFDE.

Shapes: ``S`` scenarios, ``K`` modes, ``T`` future steps, xy in metres; ``probs [S, K]`` are
mode probabilities (non-negative, each row summing to 1).

Argoverse conventions, followed throughout; which modes count and which is best is decided by
the scoring kernel :mod:`teachers.metrics.scoring` (its docstring states the tie-breaks):

* The top ``k`` modes are the ``k`` most probable (ties keep the given order); without
  ``probs`` the modes are taken in their given order, assumed sorted by confidence.
  ``top_k = 1`` therefore scores the most probable mode.
* The best mode is the one with the lowest FDE among the top ``k`` (ties go to the more
  probable mode). minADE is, by default, the ADE **of that mode** (as in the Argoverse
  evaluation code), not the lowest ADE; ``ade_of_best_fde=False`` gives the latter.
* Miss: the minFDE over the top ``k`` exceeds ``miss_threshold_m`` (2 m, Argoverse 1 rule).
* brier-minFDE: renormalise the top-``k`` probabilities to sum to 1 and add ``(1 - p)^2`` of
  the best mode to its FDE.

Masked ground truth (``valid_mask [S, T]``): ADE averages over valid steps only; FDE needs the
final step, so the per-scenario functions raise :class:`MetricInputError` for a scenario whose
final step is invalid, and :func:`summarize` excludes such scenarios from every metric (minADE
included, since its best mode is chosen by FDE) and reports how many it excluded.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from teachers.errors import MetricInputError
from teachers.metrics.names import (
    BRIER_MIN_FDE_6,
    MIN_FDE_1,
    MIN_FDE_6,
    brier_min_fde_key,
    min_ade_key,
    min_fde_key,
    miss_rate_key,
)
from teachers.metrics.scoring import (
    best_mode,
    brier_terms,
    check_probs,
    check_step_valid,
    has_final_step,
    top_k_modes,
)

ARGOVERSE_MISS_THRESHOLD_M = 2.0


def reported_top_ks(num_modes: int) -> tuple[int, ...]:
    """The Argoverse ``k`` values (1 and 6) that a model of ``num_modes`` modes can report."""
    return tuple(k for k in (1, 6) if k <= num_modes)


__all__ = [
    "ARGOVERSE_MISS_THRESHOLD_M",
    "ade",
    "brier_min_fde",
    "check_trajectories",
    "fde",
    "miss_rate",
    "min_ade_fde",
    "reported_metrics",
    "reported_top_ks",
    "summarize",
]


def check_trajectories(pred_xy: np.ndarray, gt_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a prediction / ground-truth pair and return both as float64.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.

    Returns:
        ``(pred_xy, gt_xy)`` as float64 arrays.

    Raises:
        MetricInputError: On a shape mismatch, an empty axis or a non-finite value.
    """
    pred = np.asarray(pred_xy, dtype=np.float64)
    gt = np.asarray(gt_xy, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise MetricInputError(f"pred_xy: expected shape [S, K, T, 2], got {pred.shape}")
    num, modes, steps, _ = pred.shape
    if gt.shape != (num, steps, 2):
        raise MetricInputError(
            f"gt_xy: expected shape [S, T, 2] = {(num, steps, 2)}, got {gt.shape}"
        )
    if modes == 0 or steps == 0:
        raise MetricInputError(f"pred_xy: expected K >= 1 and T >= 1, got shape {pred.shape}")
    for name, arr in (("pred_xy", pred), ("gt_xy", gt)):
        bad = ~np.isfinite(arr)
        if bad.any():
            first = int(np.argwhere(bad)[0][0])
            raise MetricInputError(f"{name}: expected finite values, scenario {first} has NaN/inf")
    return pred, gt


def _require_final_valid(valid_mask: np.ndarray | None) -> None:
    if valid_mask is not None and not has_final_step(valid_mask).all():
        first = int(np.argmin(has_final_step(valid_mask)))
        raise MetricInputError(
            f"gt_xy: FDE needs a valid final step, scenario {first} has it masked "
            "(summarize() excludes such scenarios)"
        )


def _distances(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``[S, K, T]`` L2 distance per step."""
    return np.linalg.norm(pred - gt[:, None], axis=-1)


def ade(
    pred_xy: np.ndarray, gt_xy: np.ndarray, valid_mask: np.ndarray | None = None
) -> np.ndarray:
    """Average displacement error of every mode.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None (all valid).

    Returns:
        ``[S, K]`` mean L2 distance over the (valid) steps, metres.

    Raises:
        MetricInputError: On bad inputs, or a scenario without any valid step.
    """
    pred, gt = check_trajectories(pred_xy, gt_xy)
    dist = _distances(pred, gt)
    if valid_mask is None:
        return dist.mean(axis=-1)
    mask = check_step_valid(valid_mask, pred.shape[0], pred.shape[2])
    count = mask.sum(axis=1)
    if (count == 0).any():
        raise MetricInputError(
            f"valid_mask: scenario {int(np.argmin(count))} has no valid step (expected >= 1)"
        )
    return (dist * mask[:, None]).sum(axis=-1) / count[:, None]


def fde(
    pred_xy: np.ndarray, gt_xy: np.ndarray, valid_mask: np.ndarray | None = None
) -> np.ndarray:
    """Final displacement error of every mode.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        valid_mask: ``[S, T]`` bool, or None; the final step must be valid.

    Returns:
        ``[S, K]`` L2 distance at the final step, metres.

    Raises:
        MetricInputError: On bad inputs, or a scenario whose final step is masked.
    """
    pred, gt = check_trajectories(pred_xy, gt_xy)
    if valid_mask is not None:
        _require_final_valid(check_step_valid(valid_mask, pred.shape[0], pred.shape[2]))
    return np.linalg.norm(pred[:, :, -1] - gt[:, None, -1], axis=-1)


def _best_of_top_k(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None,
    top_k: int,
    valid_mask: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(ade [S, K], fde [S, K], top [S, k], best [S])``: the kernel's top k and best by FDE."""
    pred, gt = check_trajectories(pred_xy, gt_xy)
    num, modes, _, _ = pred.shape
    # without probabilities every mode is equally probable: the top k in their given order
    order = np.zeros((num, modes)) if probs is None else check_probs(probs, num, modes)
    top = top_k_modes(order, top_k)
    ade_all = ade(pred, gt, valid_mask)
    fde_all = fde(pred, gt, valid_mask)
    return ade_all, fde_all, top, best_mode(fde_all, top)


def min_ade_fde(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None = None,
    top_k: int = 6,
    *,
    valid_mask: np.ndarray | None = None,
    ade_of_best_fde: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimum ADE and FDE over the ``top_k`` most probable modes, per scenario.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities, or None (modes in their given order).
        top_k: Number of modes scored (``1`` = the most probable mode).
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None.
        ade_of_best_fde: minADE is the ADE of the minimum-FDE mode (Argoverse); False takes
            the lowest ADE of the top ``k`` independently.

    Returns:
        ``(min_ade [S], min_fde [S])`` in metres.
    """
    ade_all, fde_all, top, best = _best_of_top_k(pred_xy, gt_xy, probs, top_k, valid_mask)
    rows = np.arange(ade_all.shape[0])
    min_ade = (ade_all[rows, best] if ade_of_best_fde
               else np.take_along_axis(ade_all, top, axis=1).min(axis=1))
    return min_ade, fde_all[rows, best]


def miss_rate(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None = None,
    top_k: int = 6,
    miss_threshold_m: float = ARGOVERSE_MISS_THRESHOLD_M,
    *,
    valid_mask: np.ndarray | None = None,
) -> float:
    """Fraction of scenarios whose minFDE over the top ``k`` modes exceeds the threshold.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities, or None (modes in their given order).
        top_k: Number of modes scored.
        miss_threshold_m: A scenario is a miss if ``minFDE > miss_threshold_m``, metres.
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None.

    Returns:
        Miss rate in [0, 1].
    """
    if not miss_threshold_m >= 0:
        raise MetricInputError(f"miss_threshold_m: expected >= 0, got {miss_threshold_m}")
    _, min_fde = min_ade_fde(pred_xy, gt_xy, probs, top_k, valid_mask=valid_mask)
    return float(np.mean(min_fde > miss_threshold_m))


def brier_min_fde(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray,
    top_k: int = 6,
    *,
    valid_mask: np.ndarray | None = None,
) -> np.ndarray:
    """brier-minFDE per scenario, by the Argoverse rule.

    Take the ``top_k`` most probable modes, renormalise their probabilities to sum to 1, pick
    the one with the lowest FDE among them and return ``FDE + (1 - p)^2`` of that mode.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities (required).
        top_k: Number of modes scored.
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None.

    Returns:
        ``[S]`` brier-minFDE (metres plus a unitless penalty in [0, 1]).
    """
    if probs is None:
        raise MetricInputError("probs: brier_min_fde needs mode probabilities, got None")
    _, fde_all, top, best = _best_of_top_k(pred_xy, gt_xy, probs, top_k, valid_mask)
    _, penalty = brier_terms(np.asarray(probs, dtype=np.float64), top, best)
    return fde_all[np.arange(top.shape[0]), best] + penalty


def summarize(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None,
    valid_mask: np.ndarray | None = None,
    *,
    top_ks: Sequence[int] = (1, 6),
    miss_threshold_m: float = ARGOVERSE_MISS_THRESHOLD_M,
) -> dict[str, float]:
    """Benchmark metrics averaged over scenarios.

    Keys, for each ``k`` in ``top_ks``: ``min_ade_{k}``, ``min_fde_{k}``, ``mr_{k}``, and for
    each ``k > 1`` when ``probs`` is given ``brier_min_fde_{k}``; plus ``num_scenarios``
    (scored) and ``num_excluded`` (scenarios whose final ground-truth step is masked, excluded
    from every metric).

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities, or None (modes in their given order, no brier).
        valid_mask: ``[S, T]`` bool valid ground-truth steps, or None (all valid).
        top_ks: The ``k`` values to report; each needs ``k <= K``.
        miss_threshold_m: Miss threshold, metres.

    Returns:
        Metric name to value (metres for ADE/FDE, a fraction for MR).

    Raises:
        MetricInputError: On bad inputs, or when no scenario has a valid final step.
    """
    pred, gt = check_trajectories(pred_xy, gt_xy)
    num, modes, steps, _ = pred.shape
    prob_arr = None if probs is None else check_probs(probs, num, modes)
    keep = np.ones(num, dtype=bool)
    mask = None
    if valid_mask is not None:
        mask = check_step_valid(valid_mask, num, steps)
        keep = has_final_step(mask)
    if not keep.any():
        raise MetricInputError(
            f"valid_mask: expected at least one scenario with a valid final step, got 0 of {num}"
        )
    pred, gt = pred[keep], gt[keep]
    prob_arr = None if prob_arr is None else prob_arr[keep]
    mask = None if mask is None else mask[keep]
    out: dict[str, float] = {}
    for k in top_ks:
        min_ade, min_fde = min_ade_fde(pred, gt, prob_arr, k, valid_mask=mask)
        out[min_ade_key(k)] = float(min_ade.mean())
        out[min_fde_key(k)] = float(min_fde.mean())
        out[miss_rate_key(k)] = float(np.mean(min_fde > miss_threshold_m))
        if prob_arr is not None and k > 1:
            out[brier_min_fde_key(k)] = float(
                brier_min_fde(pred, gt, prob_arr, k, valid_mask=mask).mean()
            )
    out["num_scenarios"] = int(keep.sum())
    out["num_excluded"] = int(num - keep.sum())
    return out


def reported_metrics(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray,
    valid_mask: np.ndarray,
) -> dict[str, float]:
    """The metrics every stage records: :func:`summarize` at the :func:`reported_top_ks`.

    What train validation (``metrics.csv``), ``teachers evaluate`` (``metrics.json``) and the
    ablation (``result.json``) write: every value a float, the counts ``num_scenarios`` and
    ``num_excluded`` included (they are recorded as ``12.0``).

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres (any float dtype; scored in float64).
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities.
        valid_mask: ``[S, T]`` bool valid ground-truth steps.

    Returns:
        Metric name (:mod:`teachers.metrics.names`) to value.
    """
    pred = np.asarray(pred_xy, np.float64)
    metrics = summarize(pred, np.asarray(gt_xy, np.float64), np.asarray(probs, np.float64),
                        valid_mask, top_ks=reported_top_ks(pred.shape[1]))
    return {k: float(v) for k, v in metrics.items()}


def per_window_errors(pred_xy: np.ndarray, gt_xy: np.ndarray, probs: np.ndarray,
                      valid_mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Each window's minFDE1, and where ``K >= 6`` its minFDE6 and brier-minFDE6, metres.

    The per-window terms whose means :func:`summarize` reports (same top-k, best mode and
    brier rules, :mod:`teachers.metrics.scoring`), for tests paired over windows.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres.
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities.
        valid_mask: ``[S, T]`` bool, or None; the final step must be valid.

    Returns:
        Key (``min_fde_1``, ``min_fde_6``, ``brier_min_fde_6``) -> ``[S]`` float64.
    """
    fde_m = fde(pred_xy, gt_xy, valid_mask)
    rows = np.arange(fde_m.shape[0])
    top_1 = top_k_modes(probs, 1)
    out = {MIN_FDE_1: fde_m[rows, top_1[:, 0]].astype(np.float64)}
    if fde_m.shape[1] >= 6:
        top_6 = top_k_modes(probs, 6)
        best = best_mode(fde_m, top_6)
        _, penalty = brier_terms(probs, top_6, best)
        out[MIN_FDE_6] = fde_m[rows, best].astype(np.float64)
        out[BRIER_MIN_FDE_6] = out[MIN_FDE_6] + penalty
    return out
