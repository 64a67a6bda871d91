"""Displacement metrics: ADE, FDE, minADE/minFDE over the top-K modes, miss rate, brier-minFDE.

Shapes: ``S`` scenarios, ``K`` modes, ``T`` future steps, xy in metres; ``probs [S, K]`` are
mode probabilities (non-negative, each row summing to 1).

Argoverse conventions, followed throughout:

* The top ``k`` modes are the ``k`` most probable (stable sort: ties keep the given order);
  without ``probs`` the modes are taken in their given order, assumed sorted by confidence.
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

PROB_SUM_ATOL = 1e-5
"""Tolerance on ``|sum(probs) - 1|`` per scenario."""

ARGOVERSE_MISS_THRESHOLD_M = 2.0


def reported_top_ks(num_modes: int) -> tuple[int, ...]:
    """The Argoverse ``k`` values (1 and 6) that a model of ``num_modes`` modes can report."""
    return tuple(k for k in (1, 6) if k <= num_modes)

__all__ = [
    "ARGOVERSE_MISS_THRESHOLD_M",
    "PROB_SUM_ATOL",
    "ade",
    "brier_min_fde",
    "check_trajectories",
    "check_valid_mask",
    "fde",
    "miss_rate",
    "min_ade_fde",
    "summarize",
    "top_k_modes",
    "validate_probs",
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


def validate_probs(
    probs: np.ndarray, num_scenarios: int, num_modes: int, atol: float = PROB_SUM_ATOL
) -> np.ndarray:
    """Check mode probabilities: shape ``[S, K]``, finite, >= 0, rows summing to 1.

    Args:
        probs: ``[S, K]`` mode probabilities.
        num_scenarios: Expected ``S``.
        num_modes: Expected ``K``.
        atol: Allowed ``|row sum - 1|``.

    Returns:
        ``probs`` as float64.

    Raises:
        MetricInputError: Naming the first offending scenario, with expected versus actual.
    """
    arr = np.asarray(probs, dtype=np.float64)
    if arr.shape != (num_scenarios, num_modes):
        raise MetricInputError(
            f"probs: expected shape [S, K] = {(num_scenarios, num_modes)}, got {arr.shape}"
        )
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise MetricInputError(f"probs: scenario {int(np.argmin(finite))} has NaN/inf")
    negative = (arr < 0).any(axis=1)
    if negative.any():
        first = int(np.argmax(negative))
        raise MetricInputError(
            f"probs: expected values >= 0, scenario {first} has min {arr[first].min():.6g}"
        )
    sums = arr.sum(axis=1)
    off = np.abs(sums - 1.0) > atol
    if off.any():
        first = int(np.argmax(off))
        raise MetricInputError(
            f"probs: expected each scenario to sum to 1 (within {atol:g}), "
            f"scenario {first} sums to {sums[first]:.6g}"
        )
    return arr


def check_valid_mask(valid_mask: np.ndarray, num_scenarios: int, num_steps: int) -> np.ndarray:
    """Check a ground-truth validity mask.

    Args:
        valid_mask: ``[S, T]`` bool.
        num_scenarios: Expected ``S``.
        num_steps: Expected ``T``.

    Returns:
        ``valid_mask`` as a bool array.

    Raises:
        MetricInputError: On a wrong shape or a non-boolean dtype.
    """
    mask = np.asarray(valid_mask)
    if mask.shape != (num_scenarios, num_steps):
        raise MetricInputError(
            f"valid_mask: expected shape [S, T] = {(num_scenarios, num_steps)}, got {mask.shape}"
        )
    if mask.dtype != np.bool_:
        raise MetricInputError(f"valid_mask: expected dtype bool, got {mask.dtype}")
    return mask


def _require_final_valid(valid_mask: np.ndarray | None) -> None:
    if valid_mask is not None and not valid_mask[:, -1].all():
        first = int(np.argmin(valid_mask[:, -1]))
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
    mask = check_valid_mask(valid_mask, pred.shape[0], pred.shape[2])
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
        _require_final_valid(check_valid_mask(valid_mask, pred.shape[0], pred.shape[2]))
    return np.linalg.norm(pred[:, :, -1] - gt[:, None, -1], axis=-1)


def top_k_modes(
    probs: np.ndarray | None, num_scenarios: int, num_modes: int, top_k: int
) -> np.ndarray:
    """Indices of the ``top_k`` most probable modes, most probable first.

    Args:
        probs: ``[S, K]`` validated probabilities, or None (modes in their given order).
        num_scenarios: ``S``.
        num_modes: ``K``.
        top_k: Number of modes to keep, ``1 <= top_k <= K``.

    Returns:
        ``[S, top_k]`` int mode indices.

    Raises:
        MetricInputError: If ``top_k`` is out of range.
    """
    if isinstance(top_k, bool) or not isinstance(top_k, int | np.integer):
        raise MetricInputError(f"top_k: expected an int, got {type(top_k).__name__}")
    if not 1 <= top_k <= num_modes:
        raise MetricInputError(f"top_k: expected 1 <= top_k <= K = {num_modes}, got {top_k}")
    if probs is None:
        return np.broadcast_to(np.arange(top_k), (num_scenarios, top_k))
    return np.argsort(-probs, axis=1, kind="stable")[:, :top_k]


def _best_of_top_k(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    probs: np.ndarray | None,
    top_k: int,
    valid_mask: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shared core: ``(ade [S, k], fde [S, k], top [S, k], best [S])`` over the top-k modes."""
    pred, gt = check_trajectories(pred_xy, gt_xy)
    num, modes, _, _ = pred.shape
    if probs is not None:
        probs = validate_probs(probs, num, modes)
    top = top_k_modes(probs, num, modes, top_k)
    rows = np.arange(num)[:, None]
    ade_top = ade(pred, gt, valid_mask)[rows, top]
    fde_top = fde(pred, gt, valid_mask)[rows, top]
    best = np.argmin(fde_top, axis=1)  # first minimum = the more probable mode on ties
    return ade_top, fde_top, top, best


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
    ade_top, fde_top, _, best = _best_of_top_k(pred_xy, gt_xy, probs, top_k, valid_mask)
    rows = np.arange(ade_top.shape[0])
    min_ade = ade_top[rows, best] if ade_of_best_fde else ade_top.min(axis=1)
    return min_ade, fde_top[rows, best]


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
    _, fde_top, top, best = _best_of_top_k(pred_xy, gt_xy, probs, top_k, valid_mask)
    rows = np.arange(top.shape[0])
    probs_top = np.asarray(probs, dtype=np.float64)[rows[:, None], top]
    # the most probable of K >= 1 normalised probabilities is >= 1/K, so the sum is > 0
    p_best = probs_top[rows, best] / probs_top.sum(axis=1)
    return fde_top[rows, best] + (1.0 - p_best) ** 2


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
    prob_arr = None if probs is None else validate_probs(probs, num, modes)
    keep = np.ones(num, dtype=bool)
    mask = None
    if valid_mask is not None:
        mask = check_valid_mask(valid_mask, num, steps)
        keep = mask[:, -1]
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
        out[f"min_ade_{k}"] = float(min_ade.mean())
        out[f"min_fde_{k}"] = float(min_fde.mean())
        out[f"mr_{k}"] = float(np.mean(min_fde > miss_threshold_m))
        if prob_arr is not None and k > 1:
            out[f"brier_min_fde_{k}"] = float(
                brier_min_fde(pred, gt, prob_arr, k, valid_mask=mask).mean()
            )
    out["num_scenarios"] = int(keep.sum())
    out["num_excluded"] = int(num - keep.sum())
    return out
