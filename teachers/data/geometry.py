"""Plane geometry shared by the data formats, the model view and the dataset sources.

Arrays in, arrays out, float64 throughout; ``[..., 2]`` is x, y in metres. This module imports
nothing from :mod:`teachers` so that every part of :mod:`teachers.data` may use it.

Each function here replaces copies that were bitwise equal on every input their callers pass
(tests/data/test_geometry.py checks that against the old formulas). Two near-copies that are
*not* bitwise equal stay where they are:

* :func:`resample_polyline` measures segments with ``np.hypot`` (the CommonRoad reader's copy,
  whose resampled bounds end up in the shards' lane centerlines); the unused copy in
  ``teachers.data.view.features`` used ``np.linalg.norm``, which differs in the last bit on
  about one segment in six.
* ``cut_polyline`` of :mod:`teachers.data.view.features` and the step lengths of
  :mod:`teachers.data.sources.timing` keep ``np.linalg.norm``, for the same reason.
"""

from __future__ import annotations

import numpy as np


def wrap_angle_rad(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi)``, computed in float64.

    ``(a + pi) mod 2 pi - pi`` with numpy's floor modulo, so ``+pi`` maps to ``-pi``; no
    ``arctan2(sin, cos)`` round trip, which would change the last bits.

    Args:
        angle_rad: ``[...]`` angles, radians (anything ``np.asarray`` takes).

    Returns:
        ``[...]`` float64 radians in ``[-pi, pi)``.
    """
    return np.mod(np.asarray(angle_rad, np.float64) + np.pi, 2.0 * np.pi) - np.pi


def vector_length(xy: np.ndarray) -> np.ndarray:
    """Euclidean length of 2-D vectors by ``np.hypot`` (no overflow, not ``np.linalg.norm``).

    Args:
        xy: ``[..., 2]`` vectors (metres, or m/s for velocities).

    Returns:
        ``[...]`` lengths in the unit of ``xy``.
    """
    return np.hypot(xy[..., 0], xy[..., 1])


def segment_lengths_m(points_m: np.ndarray) -> np.ndarray:
    """Lengths of the segments between consecutive points of a polyline or track.

    Args:
        points_m: ``[P, 2]`` points, metres.

    Returns:
        ``[P - 1]`` metres (by :func:`vector_length`).
    """
    return vector_length(np.diff(points_m, axis=0))


def heading_unit_vector(heading_rad: np.ndarray | float) -> np.ndarray:
    """Unit vectors along headings measured counter-clockwise from +x.

    Args:
        heading_rad: ``[...]`` radians.

    Returns:
        ``[..., 2]`` ``(cos, sin)``.
    """
    return np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1)


def velocity_from_speed(speed_mps: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Velocity vectors of a speed along a heading.

    Args:
        speed_mps: ``[...]`` signed speeds, m/s.
        heading_rad: ``[...]`` headings, radians CCW from +x.

    Returns:
        ``[..., 2]`` m/s (``-0.0`` where a zero speed meets a negative cosine or sine).
    """
    return np.asarray(speed_mps)[..., None] * heading_unit_vector(heading_rad)


def resample_polyline(points_m: np.ndarray, num_points: int) -> np.ndarray:
    """Resample a polyline to ``num_points`` vertices evenly spaced by arc length.

    A polyline of zero length becomes ``num_points`` copies of its first vertex.

    Args:
        points_m: ``[P, 2]`` float64 vertices, ``P >= 2``.
        num_points: Vertices of the result, >= 2.

    Returns:
        ``[num_points, 2]`` float64; first and last vertex are kept.
    """
    arc = np.concatenate([[0.0], np.cumsum(segment_lengths_m(points_m))])
    if arc[-1] <= 0.0:
        return np.repeat(points_m[:1], num_points, axis=0)
    target = np.linspace(0.0, arc[-1], num_points)
    return np.stack([np.interp(target, arc, points_m[:, 0]),
                     np.interp(target, arc, points_m[:, 1])], axis=1)
