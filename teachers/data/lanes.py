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


def split_ranges(flat: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """Views ``flat[offsets[i]:offsets[i + 1]]`` for every range (cheaper than ``np.split``).

    Args:
        flat: ``[N, ...]`` array.
        offsets: ``[R + 1]`` int64, non-decreasing.

    Returns:
        ``R`` views into ``flat``.
    """
    bounds = offsets.tolist()
    return [flat[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]


def kept_references(keep: np.ndarray, owner: np.ndarray, target: np.ndarray,
                    lane_ids: np.ndarray) -> list[np.ndarray]:
    """Per kept lane, the ids of the lanes it references that are kept too.

    Args:
        keep: ``[L]`` bool, the lanes a crop keeps.
        owner: ``[E]`` int64 lane index of each reference (successor or predecessor edge),
            sorted so each owner's references are contiguous.
        target: ``[E]`` int64 lane index each reference points to.
        lane_ids: ``[L]`` int64 lane ids.

    Returns:
        One int64 array of referenced lane ids per kept lane, in lane order.
    """
    kept = int(keep.sum())
    new_pos = np.cumsum(keep) - 1
    both = keep[owner] & keep[target]
    offsets = np.zeros(kept + 1, np.int64)
    np.cumsum(np.bincount(new_pos[owner[both]], minlength=kept), out=offsets[1:])
    return split_ranges(lane_ids[target[both]], offsets)


def kept_neighbors(keep: np.ndarray, index: np.ndarray, lane_ids: np.ndarray) -> np.ndarray:
    """Per kept lane, the id of its (left or right) neighbour if the crop keeps it, else -1.

    Args:
        keep: ``[L]`` bool, the lanes a crop keeps.
        index: ``[L]`` int64 neighbour lane index per lane, -1 for none.
        lane_ids: ``[L]`` int64 lane ids.

    Returns:
        ``[kept]`` int64 neighbour ids, -1 where there is none or it was cropped away.
    """
    index = index[keep]
    ok = index >= 0
    ok[ok] = keep[index[ok]]
    return np.where(ok, lane_ids[np.where(ok, index, 0)], -1).astype(np.int64)


def junction_lanes(lane_ids: np.ndarray, centerlines_m: list[np.ndarray],
                   successors: list[np.ndarray], predecessors: list[np.ndarray],
                   neighbors: list[np.ndarray]) -> np.ndarray:
    """Lanes that are part of a junction, from the lane graph's geometry alone.

    For maps that carry no intersection attribute (CommonRoad 2018b): a lane is in a junction
    when

    * three or more lanes meet at one of its ends: it is one of two or more successors of a
      lane (a fork: straight / turn) or one of two or more predecessors of a lane (a merge), or
    * its centerline crosses the centerline of another lane that is neither its successor,
      predecessor, neighbour, nor a branch of the same fork or merge (crossing paths inside an
      intersection). Touching at an end point is not crossing.

    Args:
        lane_ids: ``[L]`` int64 lane ids.
        centerlines_m: ``L`` arrays ``[P_l, 2]``, metres.
        successors: ``L`` int64 arrays of lane ids.
        predecessors: ``L`` int64 arrays of lane ids.
        neighbors: ``L`` int64 arrays of lane ids adjacent to each lane (left/right, any
            direction).

    Returns:
        ``[L]`` bool.
    """
    from shapely import LineString, STRtree

    count = len(lane_ids)
    if count == 0:
        return np.zeros(0, bool)
    index = {int(lane): i for i, lane in enumerate(lane_ids.tolist())}
    flagged = np.zeros(count, bool)
    related: list[set[int]] = [set() for _ in range(count)]
    for i in range(count):
        for refs in (successors[i], predecessors[i], neighbors[i]):
            for ref in refs.tolist():
                j = index.get(int(ref))
                if j is not None:
                    related[i].add(j)
                    related[j].add(i)
        for branches in (successors[i], predecessors[i]):
            members = [index[int(r)] for r in branches.tolist() if int(r) in index]
            if len(members) >= 2:
                flagged[members] = True
                for a in members:
                    related[a].update(members)
    lines = [LineString(np.asarray(c, np.float64)) for c in centerlines_m]
    tree = STRtree(lines)
    left, right = tree.query(lines, predicate="crosses")
    for a, b in zip(left.tolist(), right.tolist(), strict=True):
        if a != b and b not in related[a]:
            flagged[a] = flagged[b] = True
    return flagged
