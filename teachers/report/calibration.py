"""Do the mode scores mean anything: per-mode FDE, the best mode, reliability bins, brier terms.

Pure functions from arrays to arrays. Shapes: ``S`` scenarios, ``K`` modes, ``T`` steps, xy in
metres. ``probs [S, K]`` are a model's mode probabilities (non-negative, rows summing to 1);
``mode_valid [S, K]`` marks real modes (teacher targets may fill fewer than J slots: a padded
slot has probability 0 and is left out of every statistic here).

The *best mode* of a scenario is its lowest-FDE mode (ties go to the more probable mode, then
the lower index), as in :mod:`teachers.metrics.displacement`. The reliability diagram bins every
(scenario, mode) pair by its predicted probability and, per bin, compares the mean probability
with how often that mode is the best one: a calibrated model lies on the diagonal.
"""

from __future__ import annotations

import numpy as np

from teachers.errors import MetricInputError

__all__ = ["best_mode", "brier_terms", "expected_calibration_error", "final_displacement_m",
           "min_fde_top_k_m", "reliability_table"]


def _valid_modes(probs: np.ndarray, mode_valid: np.ndarray | None) -> np.ndarray:
    if mode_valid is None:
        return np.ones(probs.shape, bool)
    mode_valid = np.asarray(mode_valid, bool)
    if mode_valid.shape != probs.shape:
        raise MetricInputError(f"mode_valid {mode_valid.shape} does not match probs "
                               f"{probs.shape}")
    if not mode_valid.any(axis=1).all():
        raise MetricInputError(f"scenario {int(np.flatnonzero(~mode_valid.any(axis=1))[0])} "
                               "has no valid mode")
    return mode_valid


def final_displacement_m(pred_xy_m: np.ndarray, gt_xy_m: np.ndarray) -> np.ndarray:
    """Distance of every mode's last point from the last ground-truth point.

    Args:
        pred_xy_m: ``[S, K, T, 2]`` predictions, metres.
        gt_xy_m: ``[S, T, 2]`` ground truth, metres (its last step must be observed; callers
            drop scenarios where it is not).

    Returns:
        ``[S, K]`` float64 FDE, metres.
    """
    pred = np.asarray(pred_xy_m, np.float64)
    gt = np.asarray(gt_xy_m, np.float64)
    if pred.ndim != 4 or gt.shape != (pred.shape[0], pred.shape[2], 2):
        raise MetricInputError(f"pred_xy_m {pred.shape} / gt_xy_m {gt.shape}: expected "
                               "[S, K, T, 2] / [S, T, 2]")
    return np.asarray(np.linalg.norm(pred[:, :, -1] - gt[:, None, -1], axis=-1))


def best_mode(fde_m: np.ndarray, probs: np.ndarray,
              mode_valid: np.ndarray | None = None) -> np.ndarray:
    """Index of each scenario's lowest-FDE mode.

    Args:
        fde_m: ``[S, K]`` FDE per mode, metres.
        probs: ``[S, K]`` mode probabilities (break ties: the more probable mode wins).
        mode_valid: ``[S, K]`` bool real modes, or None (all).

    Returns:
        ``[S]`` int64 mode indices.
    """
    fde = np.asarray(fde_m, np.float64)
    probs = np.asarray(probs, np.float64)
    valid = _valid_modes(probs, mode_valid)
    # Lexicographic: lowest FDE, then highest probability, then lowest index.
    order = np.lexsort((np.broadcast_to(np.arange(fde.shape[1]), fde.shape), -probs,
                        np.where(valid, fde, np.inf)), axis=1)
    return np.asarray(order[:, 0], np.int64)


def min_fde_top_k_m(fde_m: np.ndarray, probs: np.ndarray, top_k: int,
                    mode_valid: np.ndarray | None = None) -> np.ndarray:
    """MinFDE over the ``top_k`` most probable valid modes (``top_k=1``: the top mode's FDE).

    Returns:
        ``[S]`` float64, metres.
    """
    fde = np.asarray(fde_m, np.float64)
    probs = np.asarray(probs, np.float64)
    valid = _valid_modes(probs, mode_valid)
    order = np.argsort(np.where(valid, -probs, np.inf), axis=1, kind="stable")[:, :top_k]
    rows = np.arange(len(fde))[:, None]
    return np.asarray(np.where(valid[rows, order], fde[rows, order], np.inf).min(axis=1))


def brier_terms(fde_m: np.ndarray, probs: np.ndarray, top_k: int = 6,
                mode_valid: np.ndarray | None = None) -> dict[str, float]:
    """brier-minFDE spelled out: minFDE over the top ``k`` plus the mean ``(1 - p_best)^2``.

    The top-``k`` probabilities are renormalised to sum to 1 (the Argoverse rule); ``p_best``
    is the renormalised probability of the lowest-FDE mode among them.

    Returns:
        ``min_fde_m`` (mean minFDE over the top k, metres), ``penalty_m`` (mean
        ``(1 - p_best)^2``, counted in metres by the metric), ``brier_min_fde_m`` (their sum),
        ``uniform_penalty_m`` (the penalty of equal scores over the valid top-k modes, mean
        over scenarios) and ``mean_best_prob`` (mean ``p_best``).
    """
    fde = np.asarray(fde_m, np.float64)
    probs = np.asarray(probs, np.float64)
    valid = _valid_modes(probs, mode_valid)
    k = min(top_k, fde.shape[1])
    order = np.argsort(np.where(valid, -probs, np.inf), axis=1, kind="stable")[:, :k]
    rows = np.arange(len(fde))[:, None]
    top_valid = valid[rows, order]
    top_prob = np.where(top_valid, probs[rows, order], 0.0)
    top_prob = top_prob / top_prob.sum(axis=1, keepdims=True)
    best = best_mode(fde[rows, order], top_prob, top_valid)
    p_best = top_prob[np.arange(len(fde)), best]
    min_fde = fde[rows, order][np.arange(len(fde)), best]
    penalty = (1.0 - p_best) ** 2
    uniform = (1.0 - 1.0 / top_valid.sum(axis=1)) ** 2
    return {"min_fde_m": float(min_fde.mean()), "penalty_m": float(penalty.mean()),
            "brier_min_fde_m": float((min_fde + penalty).mean()),
            "uniform_penalty_m": float(uniform.mean()), "mean_best_prob": float(p_best.mean())}


def reliability_table(probs: np.ndarray, best: np.ndarray, num_bins: int = 10,
                      mode_valid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Reliability bins of predicted mode probability against being the best mode.

    Every valid (scenario, mode) pair falls into one of ``num_bins`` equal-width bins of
    ``[0, 1]`` (the last bin is closed: p = 1 goes there).

    Args:
        probs: ``[S, K]`` mode probabilities.
        best: ``[S]`` index of each scenario's best mode (:func:`best_mode`).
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
    valid = _valid_modes(probs, mode_valid)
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
