"""Scenario subsets for breakdowns of the metrics (where multi-modality lives)."""

from __future__ import annotations

import numpy as np

__all__ = ["DEFAULT_INTERSECTION_RADIUS_M", "near_intersection"]

#: A window is an intersection window when its focal path passes this close to a junction lane.
DEFAULT_INTERSECTION_RADIUS_M = 5.0


def near_intersection(lane_xy_m: np.ndarray, lane_valid: np.ndarray,
                      lane_is_intersection: np.ndarray, path_xy_m: np.ndarray,
                      path_valid: np.ndarray,
                      radius_m: float = DEFAULT_INTERSECTION_RADIUS_M) -> np.ndarray:
    """Which scenarios' focal path comes within ``radius_m`` of a junction lane point.

    Args:
        lane_xy_m: ``[S, L, P, 2]`` lane points, metres, same frame as the path.
        lane_valid: ``[S, L, P]`` bool, real (not padding) points.
        lane_is_intersection: ``[S, L]`` bool, junction lanes.
        path_xy_m: ``[S, Q, 2]`` focal positions (e.g. the last observed step and the
            ground-truth future), metres.
        path_valid: ``[S, Q]`` bool.
        radius_m: Distance threshold, metres (> 0).

    Returns:
        ``[S]`` bool; False where the scenario has no junction lane or no valid path point.

    Raises:
        ValueError: On mismatched shapes or a radius that is not positive.
    """
    if not radius_m > 0:
        raise ValueError(f"radius_m: expected > 0, got {radius_m}")
    s, lanes, points = lane_valid.shape
    if lane_xy_m.shape != (s, lanes, points, 2) or lane_is_intersection.shape != (s, lanes):
        raise ValueError(f"lane_xy_m {lane_xy_m.shape}, lane_valid {lane_valid.shape} and "
                         f"lane_is_intersection {lane_is_intersection.shape} do not match")
    if path_xy_m.ndim != 3 or path_xy_m.shape[0] != s or path_xy_m.shape[2] != 2 or \
            path_valid.shape != path_xy_m.shape[:2]:
        raise ValueError(f"path_xy_m {path_xy_m.shape} / path_valid {path_valid.shape}: "
                         f"expected [S={s}, Q, 2] / [S, Q]")
    junction = (lane_valid & lane_is_intersection[:, :, None]).reshape(s, -1)  # [S, L*P]
    out = np.zeros(s, bool)
    for i in np.flatnonzero(junction.any(axis=1) & path_valid.any(axis=1)):
        pts = lane_xy_m[i].reshape(-1, 2)[junction[i]]
        path = path_xy_m[i][path_valid[i]]
        gap = np.linalg.norm(pts[:, None, :] - path[None, :, :], axis=-1)
        out[i] = bool(gap.min() <= radius_m)
    return out
