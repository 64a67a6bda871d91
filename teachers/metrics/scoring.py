"""The scoring kernel: which modes count, which one is best, its brier term, the validity masks.

Every metric, table and report picks modes through these functions (train validation,
``teachers evaluate``, the HTML report, the ablation), so that no two of them can disagree on
which mode is best. Pure functions from arrays to arrays. Shapes: ``S`` scenarios, ``K`` modes,
``T`` future steps, ``k`` selected modes; ``probs [S, K]`` are mode probabilities,
``mode_valid [S, K]`` marks real modes (teacher targets may fill fewer than ``K`` slots: a
padded slot has probability 0), ``valid_mask [S, T]`` marks observed ground-truth steps.

The rules (Argoverse), each with its one tie-break:

* **Top k** (:func:`top_k_modes`): the ``k`` most probable valid modes, most probable first.
  Equal probabilities keep the lower mode index first (a stable sort). Such ties are real: the
  uniform scores of an untrained model, equal logits that a float32 softmax maps to equal
  probabilities, padded teacher slots of probability 0. Without probabilities every mode is
  equally probable, so the top ``k`` are the first ``k`` modes in their given order. Invalid
  modes sort after every valid one.
* **Best mode** (:func:`best_mode`): the mode of lowest error (FDE, or ADE) among the top
  ``k``; equal errors go to the mode earlier in the top-``k`` order, i.e. the more probable,
  then the lower index. An invalid mode is never best.
* **Brier term** (:func:`brier_terms`): renormalise the probabilities of the valid top-``k``
  modes to sum to 1; ``p_best`` is the best mode's, the penalty ``(1 - p_best)^2``.
"""

from __future__ import annotations

import numpy as np

from teachers.errors import MetricInputError

__all__ = [
    "PROB_SUM_ATOL",
    "best_mode",
    "brier_terms",
    "check_mode_valid",
    "check_probs",
    "check_step_valid",
    "has_final_step",
    "top_k_modes",
]

PROB_SUM_ATOL = 1e-5
"""Tolerance on ``|sum(probs) - 1|`` per scenario."""


def check_probs(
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


def check_step_valid(valid_mask: np.ndarray, num_scenarios: int, num_steps: int) -> np.ndarray:
    """Check a ground-truth step validity mask.

    Args:
        valid_mask: ``[S, T]`` bool, observed ground-truth steps.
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


def has_final_step(valid_mask: np.ndarray) -> np.ndarray:
    """Which scenarios FDE can score: those whose final ground-truth step is observed.

    Args:
        valid_mask: ``[S, T]`` bool, observed ground-truth steps.

    Returns:
        ``[S]`` bool.
    """
    return np.asarray(np.asarray(valid_mask)[:, -1], bool)


def check_mode_valid(mode_valid: np.ndarray | None, num_scenarios: int,
                     num_modes: int) -> np.ndarray:
    """Check a mode validity mask (None: every mode is real).

    Args:
        mode_valid: ``[S, K]`` bool real modes, or None.
        num_scenarios: Expected ``S``.
        num_modes: Expected ``K``.

    Returns:
        ``[S, K]`` bool.

    Raises:
        MetricInputError: On a wrong shape, or a scenario without any valid mode.
    """
    if mode_valid is None:
        return np.ones((num_scenarios, num_modes), bool)
    valid = np.asarray(mode_valid, bool)
    if valid.shape != (num_scenarios, num_modes):
        raise MetricInputError(f"mode_valid: expected shape [S, K] = "
                               f"{(num_scenarios, num_modes)}, got {valid.shape}")
    if not valid.any(axis=1).all():
        raise MetricInputError(f"mode_valid: scenario "
                               f"{int(np.flatnonzero(~valid.any(axis=1))[0])} has no valid mode")
    return valid


def top_k_modes(probs: np.ndarray, top_k: int,
                mode_valid: np.ndarray | None = None) -> np.ndarray:
    """Indices of the ``top_k`` most probable valid modes, most probable first.

    Tie-break: equal probabilities keep the lower mode index first; invalid modes come after
    every valid one (so with fewer valid modes than ``top_k`` the last picks are invalid).

    Args:
        probs: ``[S, K]`` mode probabilities (equal values everywhere: the given order).
        top_k: Number of modes to keep, ``1 <= top_k <= K``.
        mode_valid: ``[S, K]`` bool real modes, or None (all).

    Returns:
        ``[S, top_k]`` int64 mode indices.

    Raises:
        MetricInputError: If ``top_k`` is not an int in ``1 .. K``, or on a bad ``mode_valid``.
    """
    prob = np.asarray(probs, np.float64)
    if prob.ndim != 2:
        raise MetricInputError(f"probs: expected shape [S, K], got {prob.shape}")
    num, modes = prob.shape
    if isinstance(top_k, bool) or not isinstance(top_k, int | np.integer):
        raise MetricInputError(f"top_k: expected an int, got {type(top_k).__name__}")
    if not 1 <= top_k <= modes:
        raise MetricInputError(f"top_k: expected 1 <= top_k <= K = {modes}, got {top_k}")
    key = -prob if mode_valid is None else np.where(
        check_mode_valid(mode_valid, num, modes), -prob, np.inf)
    return np.asarray(np.argsort(key, axis=1, kind="stable")[:, :top_k], np.int64)


def best_mode(error_m: np.ndarray, top: np.ndarray,
              mode_valid: np.ndarray | None = None) -> np.ndarray:
    """Index of each scenario's lowest-error mode among its top ``k``.

    Tie-break: of equal errors, the mode earlier in ``top`` (the more probable, then the lower
    index) wins. An invalid mode is never best while a valid one is among ``top``.

    Args:
        error_m: ``[S, K]`` error per mode (FDE or ADE), metres.
        top: ``[S, k]`` mode indices from :func:`top_k_modes` (``k = K``: the best of all).
        mode_valid: ``[S, K]`` bool real modes, or None (all).

    Returns:
        ``[S]`` int64 mode indices (into ``K``).

    Raises:
        MetricInputError: On mismatched shapes or a bad ``mode_valid``.
    """
    error = np.asarray(error_m, np.float64)
    top = np.asarray(top)
    if error.ndim != 2 or top.ndim != 2 or top.shape[0] != error.shape[0]:
        raise MetricInputError(f"error_m {error.shape} / top {top.shape}: expected [S, K] / "
                               "[S, k]")
    error_top = np.take_along_axis(error, top, axis=1)
    if mode_valid is not None:
        valid = check_mode_valid(mode_valid, *error.shape)
        error_top = np.where(np.take_along_axis(valid, top, axis=1), error_top, np.inf)
    # argmin takes the first minimum: the earlier, more probable mode on ties
    position = np.argmin(error_top, axis=1)
    return np.asarray(top[np.arange(len(top)), position], np.int64)


def brier_terms(probs: np.ndarray, top: np.ndarray, best: np.ndarray,
                mode_valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The best mode's renormalised probability and its brier penalty ``(1 - p_best)^2``.

    The probabilities of the valid modes of ``top`` are renormalised to sum to 1 (the
    Argoverse rule: ``top_k = 1`` gives ``p_best = 1``).

    Args:
        probs: ``[S, K]`` mode probabilities.
        top: ``[S, k]`` the top-``k`` modes (:func:`top_k_modes`).
        best: ``[S]`` the best of them (:func:`best_mode`).
        mode_valid: ``[S, K]`` bool real modes, or None (all).

    Returns:
        ``(p_best [S], penalty [S])``; the penalty, unitless in [0, 1], is added to a minFDE in
        metres by brier-minFDE.
    """
    prob = np.asarray(probs, np.float64)
    prob_top = np.take_along_axis(prob, np.asarray(top), axis=1)
    if mode_valid is not None:
        valid = check_mode_valid(mode_valid, *prob.shape)
        prob_top = np.where(np.take_along_axis(valid, np.asarray(top), axis=1), prob_top, 0.0)
    # the most probable of K >= 1 normalised probabilities is >= 1/K, so the sum is > 0
    p_best = prob[np.arange(len(prob)), np.asarray(best)] / prob_top.sum(axis=1)
    return p_best, (1.0 - p_best) ** 2
