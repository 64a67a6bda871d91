"""Lane-map geometry shared by the source adapters."""

from __future__ import annotations

import numpy as np


def polyline_distances_m(points_m: np.ndarray, offsets: np.ndarray,
                         center_xy_m: np.ndarray) -> np.ndarray:
    """Distance from one point to each of ``L`` polylines stored back to back.

    Args:
        points_m: ``[P, 2]`` float64 vertices of all polylines, metres.
        offsets: ``[L + 1]`` int64; polyline ``l`` is ``points_m[offsets[l]:offsets[l + 1]]``
            and has at least 2 vertices.
        center_xy_m: ``[2]`` query point, metres.

    Returns:
        ``[L]`` float64, the smallest point-to-segment distance per polyline, metres.
    """
    num_lines = len(offsets) - 1
    if num_lines == 0:
        return np.zeros(0, np.float64)
    start, end = points_m[:-1], points_m[1:]
    seg = end - start
    rel = center_xy_m[None, :] - start
    seg_len2 = np.einsum("ij,ij->i", seg, seg)
    frac = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(seg_len2, 1e-12), 0.0, 1.0)
    dist = np.hypot(*(rel - frac[:, None] * seg).T)
    # Pairs that join the last vertex of one polyline to the first of the next are no segment.
    dist[offsets[1:-1] - 1] = np.inf
    return np.minimum.reduceat(dist, offsets[:-1])
