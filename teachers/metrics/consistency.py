"""Temporal inconsistency between predictions of windows shifted in time (the paper's Fig. 4).

``pred_a_xy [S, K, T, 2]`` is predicted from the original window and ``pred_b_xy`` from the
window shifted by ``s`` steps, both in one frame, metres; ``pred_b_xy[:, :, t]`` is the
waypoint of original step ``t + s``. Modes are paired by the matching of the temporal
consistency loss (:func:`teachers.losses.consistency.match_trajectories`, reused here through a
float64 torch view so that the matching exists once), and the inconsistency is the L2 distance
between paired waypoints on the ``T - s`` overlapping steps.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from teachers.errors import LossInputError, MetricInputError
from teachers.losses.consistency import MATCHING_STRATEGIES, MatchingStrategy, match_trajectories
from teachers.losses.wta import Similarity

__all__ = [
    "inconsistency_curve_from_predictions",
    "temporal_inconsistency",
    "temporal_inconsistency_per_scenario",
]


def _check_pair(pred_a_xy: np.ndarray, pred_b_xy: np.ndarray, shift_steps: int) -> tuple[
    np.ndarray, np.ndarray
]:
    pred_a = np.asarray(pred_a_xy, dtype=np.float64)
    pred_b = np.asarray(pred_b_xy, dtype=np.float64)
    if pred_a.ndim != 4 or pred_a.shape[-1] != 2 or 0 in pred_a.shape:
        raise MetricInputError(f"pred_a_xy: expected shape [S, K, T, 2], got {pred_a.shape}")
    if pred_b.shape != pred_a.shape:
        raise MetricInputError(
            f"pred_b_xy: expected the shape of pred_a_xy {pred_a.shape}, got {pred_b.shape}"
        )
    for name, arr in (("pred_a_xy", pred_a), ("pred_b_xy", pred_b)):
        bad = ~np.isfinite(arr)
        if bad.any():
            first = int(np.argwhere(bad)[0][0])
            raise MetricInputError(f"{name}: expected finite values, scenario {first} has NaN/inf")
    num_steps = pred_a.shape[2]
    if isinstance(shift_steps, bool) or not isinstance(shift_steps, int | np.integer):
        raise MetricInputError(f"shift_steps: expected an int, got {type(shift_steps).__name__}")
    if not 0 <= shift_steps < num_steps:
        raise MetricInputError(
            f"shift_steps: expected 0 <= s < T = {num_steps}, got {shift_steps}"
        )
    return pred_a, pred_b


def temporal_inconsistency_per_scenario(
    pred_a_xy: np.ndarray,
    pred_b_xy: np.ndarray,
    shift_steps: int,
    matching: MatchingStrategy = "bidirectional",
    similarity: Similarity = "fde",
) -> np.ndarray:
    """Mean L2 distance between matched modes' overlapping waypoints, per scenario.

    Args:
        pred_a_xy: ``[S, K, T, 2]`` predictions of the original window, metres.
        pred_b_xy: ``[S, K, T, 2]`` predictions of the window shifted by ``s``, same frame.
        shift_steps: Shift ``s`` in steps, ``0 <= s < T``.
        matching: Matching strategy (``"forward"``, ``"backward"``, ``"bidirectional"``,
            ``"hungarian"``); bidirectional duplicates count once.
        similarity: Matching similarity, ``"fde"`` or ``"ade"``.

    Returns:
        ``[S]`` metres: per scenario, the L2 distance averaged over overlapping steps and then
        over matched pairs.

    Raises:
        MetricInputError: On bad shapes, NaN, an out-of-range shift or an unknown option.
    """
    pred_a, pred_b = _check_pair(pred_a_xy, pred_b_xy, shift_steps)
    shift = int(shift_steps)
    if matching not in MATCHING_STRATEGIES:
        raise MetricInputError(f"matching: expected one of {MATCHING_STRATEGIES}, got {matching!r}")
    try:
        pairs = match_trajectories(
            torch.from_numpy(pred_a), torch.from_numpy(pred_b), shift, matching, similarity
        )
    except LossInputError as err:
        raise MetricInputError(str(err)) from err
    idx_a, idx_b = pairs.idx_a.numpy(), pairs.idx_b.numpy()
    pair_mask = pairs.pair_mask.numpy()
    num_steps = pred_a.shape[2]
    rows = np.arange(pred_a.shape[0])[:, None]
    overlap_a = pred_a[:, :, shift:][rows, idx_a]  # [S, P, T-s, 2]
    overlap_b = pred_b[:, :, : num_steps - shift][rows, idx_b]
    per_pair = np.linalg.norm(overlap_a - overlap_b, axis=-1).mean(axis=-1)  # [S, P]
    return (per_pair * pair_mask).sum(axis=1) / pair_mask.sum(axis=1)


def temporal_inconsistency(
    pred_a_xy: np.ndarray,
    pred_b_xy: np.ndarray,
    shift_steps: int,
    matching: MatchingStrategy = "bidirectional",
    similarity: Similarity = "fde",
) -> float:
    """Temporal inconsistency averaged over scenarios, metres.

    See :func:`temporal_inconsistency_per_scenario` for the arguments.

    Args:
        pred_a_xy: ``[S, K, T, 2]`` predictions of the original window, metres.
        pred_b_xy: ``[S, K, T, 2]`` predictions of the shifted window, same frame, metres.
        shift_steps: Shift ``s`` in steps.
        matching: Matching strategy.
        similarity: Matching similarity.

    Returns:
        Mean over scenarios of the per-scenario inconsistency, metres.
    """
    return float(
        temporal_inconsistency_per_scenario(
            pred_a_xy, pred_b_xy, shift_steps, matching, similarity
        ).mean()
    )


def inconsistency_curve_from_predictions(
    preds_by_shift: Mapping[int, np.ndarray],
    base_xy: np.ndarray,
    matching: MatchingStrategy = "bidirectional",
    similarity: Similarity = "fde",
) -> dict[int, float]:
    """Temporal inconsistency as a function of the shift ``s``, from given predictions (Fig. 4).

    Pure: the predictions of every shifted window are given. The evaluation's curve, which
    runs a model on each shifted window and skips scenarios unobserved at that shift, is
    :func:`teachers.evaluate.inconsistency_curve_of_model`.

    Args:
        preds_by_shift: ``{s: [S, K, T, 2]}`` predictions of the window shifted by ``s``
            (``1 <= s < T``), in the frame of ``base_xy``, metres.
        base_xy: ``[S, K, T, 2]`` predictions of the unshifted window, metres.
        matching: Matching strategy.
        similarity: Matching similarity.

    Returns:
        ``{s: inconsistency in metres}`` with the shifts in increasing order.

    Raises:
        MetricInputError: On an empty mapping, a shift < 1, or bad predictions.
    """
    if not preds_by_shift:
        raise MetricInputError("preds_by_shift: expected at least one shift, got none")
    for shift in preds_by_shift:
        if isinstance(shift, bool) or not isinstance(shift, int | np.integer) or shift < 1:
            raise MetricInputError(f"preds_by_shift: expected int shifts >= 1, got {shift!r}")
    curve: dict[int, float] = {}
    for shift in sorted(preds_by_shift):
        curve[int(shift)] = temporal_inconsistency(
            base_xy, preds_by_shift[shift], int(shift), matching, similarity
        )
    return curve
