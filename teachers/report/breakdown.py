"""Where a model fails: scenario kinds, history-speed bins and per-group means.

Pure functions from arrays to arrays; ``S`` scenarios. A scenario's *manoeuvre* comes from the
turn label a simulated scenario records (``source_ids["turn"]``: straight / left / right /
uturn, from its heading change over the future), with "lane change" split off the straight
ones: a straight window whose ground-truth end lies at least :data:`LANE_CHANGE_OFFSET_M` to the
side of the line through the last observed position along the last observed heading, with a
heading change of at most :data:`LANE_CHANGE_MAX_HEADING_RAD` (a lane's width is about 3.2 m,
so half of it rules out drift within the lane, and the heading bound rules out bends).
Scenarios without a turn label (CommonRoad, Argoverse) have no manoeuvre; every scenario has a
junction flag (:func:`teachers.metrics.subsets.near_intersection`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from teachers.errors import MetricInputError

__all__ = ["DEFAULT_SPEED_EDGES_MPS", "LANE_CHANGE_MAX_HEADING_RAD", "LANE_CHANGE_OFFSET_M",
           "MANOEUVRES", "group_means", "manoeuvres", "speed_bins"]

#: Lateral offset of the ground-truth end (m) from which a straight window is a lane change.
LANE_CHANGE_OFFSET_M = 1.6
#: Largest heading change over the future (rad) of a lane change (10 degrees).
LANE_CHANGE_MAX_HEADING_RAD = float(np.deg2rad(10.0))
#: Manoeuvre labels, in display order.
MANOEUVRES: tuple[str, ...] = ("straight", "lane change", "left", "right", "uturn")
#: Edges (m/s) of the history-speed bins: the last bin is open above.
DEFAULT_SPEED_EDGES_MPS: tuple[float, ...] = (0.0, 2.0, 5.0, 10.0, 15.0)


def manoeuvres(turn: Sequence[str | None], lateral_offset_m: np.ndarray,
               heading_change_rad: np.ndarray) -> list[str | None]:
    """Each scenario's manoeuvre label (None without a recorded turn).

    Args:
        turn: ``S`` recorded turn labels (``"straight"``, ``"left"``, ...) or None.
        lateral_offset_m: ``[S]`` signed offset of the ground-truth end from the line along
            the last observed heading (the y of the end in the focal agent frame), metres.
        heading_change_rad: ``[S]`` heading change over the future, radians.

    Returns:
        ``S`` labels from :data:`MANOEUVRES`, or None.
    """
    lateral = np.asarray(lateral_offset_m, np.float64)
    heading = np.asarray(heading_change_rad, np.float64)
    if lateral.shape != (len(turn),) or heading.shape != (len(turn),):
        raise MetricInputError(f"lateral_offset_m {lateral.shape} / heading_change_rad "
                               f"{heading.shape}: expected [{len(turn)}]")
    out: list[str | None] = []
    for label, offset, change in zip(turn, lateral, heading, strict=True):
        if label == "straight" and abs(offset) >= LANE_CHANGE_OFFSET_M and \
                abs(change) <= LANE_CHANGE_MAX_HEADING_RAD:
            out.append("lane change")
        else:
            out.append(label if label in MANOEUVRES else None)
    return out


def speed_bins(speed_mps: np.ndarray,
               edges_mps: Sequence[float] = DEFAULT_SPEED_EDGES_MPS) -> list[str]:
    """Label of each scenario's history-speed bin, e.g. ``"2-5 m/s"`` or ``">= 15 m/s"``.

    Args:
        speed_mps: ``[S]`` focal speed at the last observed step, m/s.
        edges_mps: Increasing bin edges, the first at most the lowest speed.

    Returns:
        ``S`` labels; the labels in order are :func:`speed_bin_labels` of ``edges_mps``.
    """
    speed = np.asarray(speed_mps, np.float64)
    edges = np.asarray(edges_mps, np.float64)
    if edges.ndim != 1 or len(edges) < 1 or np.any(np.diff(edges) <= 0):
        raise MetricInputError(f"edges_mps {list(edges_mps)}: expected increasing values")
    labels = speed_bin_labels(edges_mps)
    index = np.clip(np.searchsorted(edges, speed, side="right") - 1, 0, len(edges) - 1)
    return [labels[i] for i in index]


def speed_bin_labels(edges_mps: Sequence[float] = DEFAULT_SPEED_EDGES_MPS) -> list[str]:
    """Display labels of the bins of :func:`speed_bins`, slowest first."""
    edges = [float(e) for e in edges_mps]
    labels = [f"{lo:g}-{hi:g} m/s" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    return [*labels, f">= {edges[-1]:g} m/s"]


def group_means(values: np.ndarray, groups: Sequence[str | None],
                order: Sequence[str]) -> list[tuple[str, int, float]]:
    """Mean of ``values`` per group, in ``order``, leaving out empty groups and None.

    Args:
        values: ``[S]`` per-scenario values (e.g. minFDE6, metres).
        groups: ``S`` group labels or None (in no group).
        order: Groups to report, in display order.

    Returns:
        ``(group, count, mean)`` for every group of ``order`` with at least one scenario.
    """
    values = np.asarray(values, np.float64)
    if values.shape != (len(groups),):
        raise MetricInputError(f"values {values.shape}: expected [{len(groups)}]")
    labels = np.asarray([g if g is not None else "" for g in groups], dtype=object)
    out = []
    for name in order:
        keep = labels == name
        if keep.any():
            out.append((name, int(keep.sum()), float(values[keep].mean())))
    return out
