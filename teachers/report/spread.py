"""How the teachers look: spread of the targets, k-means inertia, coverage of the ground truth.

Pure numpy. Shapes: ``S`` scenarios, ``J`` teacher targets, ``P`` member trajectories (members
x modes), ``T`` steps, xy in metres, all in the same (focal agent) frame.
"""

from __future__ import annotations

import numpy as np

from teachers.errors import MetricInputError

__all__ = ["COVERAGE_RADIUS_M", "kmeans_inertia_m2", "target_spread_m", "within_radius"]

#: Radius (m) of "the ground truth lies near a candidate": the Argoverse miss threshold.
COVERAGE_RADIUS_M = 2.0


def target_spread_m(target_xy_m: np.ndarray, target_conf: np.ndarray,
                    target_mask: np.ndarray) -> np.ndarray:
    """How far the teachers disagree: weighted RMS distance of target ends from their mean.

    ``sqrt(sum_j c_j |e_j - mean_e|^2)`` with ``e_j`` the end point of target j, ``c_j`` its
    confidence (renormalised over the valid targets) and ``mean_e = sum_j c_j e_j``.

    Args:
        target_xy_m: ``[S, J, T, 2]`` teacher targets, metres.
        target_conf: ``[S, J]`` confidences.
        target_mask: ``[S, J]`` bool valid targets (at least one per scenario).

    Returns:
        ``[S]`` float64 spread, metres (0 for a single target).
    """
    xy = np.asarray(target_xy_m, np.float64)
    mask = np.asarray(target_mask, bool)
    if xy.ndim != 4 or xy.shape[:2] != mask.shape or np.shape(target_conf) != mask.shape:
        raise MetricInputError(f"target_xy_m {xy.shape}, target_conf {np.shape(target_conf)}, "
                               f"target_mask {mask.shape}: expected [S, J, T, 2], [S, J], [S, J]")
    conf = np.where(mask, np.asarray(target_conf, np.float64), 0.0)
    total = conf.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise MetricInputError(f"scenario {int(np.flatnonzero(total[:, 0] <= 0)[0])}: no "
                               "valid target with positive confidence")
    weight = conf / total
    end = xy[:, :, -1]
    mean = (weight[:, :, None] * end).sum(axis=1, keepdims=True)
    return np.asarray(np.sqrt((weight * np.square(end - mean).sum(axis=-1)).sum(axis=1)))


def kmeans_inertia_m2(traj_xy_m: np.ndarray, weights: np.ndarray, centroid_xy_m: np.ndarray,
                      centroid_mask: np.ndarray) -> np.ndarray:
    """The weighted k-means objective of the targets over the members' trajectories.

    ``sum_p w_p min_j |x_p - c_j|^2``, the squared distance summed over all T steps and both
    coordinates (the space the cluster stage runs k-means in).

    Args:
        traj_xy_m: ``[S, P, T, 2]`` member trajectories, metres.
        weights: ``[S, P]`` their weights (each member's scores over the members present).
        centroid_xy_m: ``[S, J, T, 2]`` teacher targets, metres.
        centroid_mask: ``[S, J]`` bool valid targets (at least one per scenario).

    Returns:
        ``[S]`` float64 inertia, m^2.
    """
    x = np.asarray(traj_xy_m, np.float64)
    c = np.asarray(centroid_xy_m, np.float64)
    mask = np.asarray(centroid_mask, bool)
    w = np.asarray(weights, np.float64)
    if x.ndim != 4 or c.ndim != 4 or w.shape != x.shape[:2] or mask.shape != c.shape[:2] or \
            x.shape[0] != c.shape[0] or x.shape[2:] != c.shape[2:]:
        raise MetricInputError(f"traj_xy_m {x.shape}, weights {w.shape}, centroid_xy_m "
                               f"{c.shape}, centroid_mask {mask.shape}: expected [S, P, T, 2], "
                               "[S, P], [S, J, T, 2], [S, J]")
    if not mask.any(axis=1).all():
        raise MetricInputError(f"scenario {int(np.flatnonzero(~mask.any(axis=1))[0])} has no "
                               "valid target")
    d2 = np.square(x[:, :, None] - c[:, None]).sum(axis=(-1, -2))  # [S, P, J]
    nearest = np.where(mask[:, None, :], d2, np.inf).min(axis=2)
    return np.asarray((w * nearest).sum(axis=1))


def within_radius(candidate_xy_m: np.ndarray, candidate_valid: np.ndarray, gt_xy_m: np.ndarray,
                  radius_m: float = COVERAGE_RADIUS_M) -> np.ndarray:
    """Whether the ground-truth end lies within ``radius_m`` of some candidate's end.

    Args:
        candidate_xy_m: ``[S, C, T, 2]`` candidates (teacher targets, or all member modes).
        candidate_valid: ``[S, C]`` bool, candidates to consider.
        gt_xy_m: ``[S, T, 2]`` ground truth, its last step observed.
        radius_m: Threshold, metres (> 0).

    Returns:
        ``[S]`` bool.
    """
    if not radius_m > 0:
        raise MetricInputError(f"radius_m: expected > 0, got {radius_m}")
    cand = np.asarray(candidate_xy_m, np.float64)
    gt = np.asarray(gt_xy_m, np.float64)
    valid = np.asarray(candidate_valid, bool)
    if cand.ndim != 4 or valid.shape != cand.shape[:2] or gt.shape != (cand.shape[0],
                                                                       *cand.shape[2:]):
        raise MetricInputError(f"candidate_xy_m {cand.shape}, candidate_valid {valid.shape}, "
                               f"gt_xy_m {gt.shape}: expected [S, C, T, 2], [S, C], [S, T, 2]")
    gap = np.linalg.norm(cand[:, :, -1] - gt[:, None, -1], axis=-1)
    return np.asarray((np.where(valid, gap, np.inf) <= radius_m).any(axis=1))
