"""The lane graph every source adapter builds, and the lane-map geometry behind its crops.

:class:`LaneGraph` holds every lane of one map (an Argoverse log map archive or city map, the
lanelets of a CommonRoad file, the drivable lanes of a SUMO network) as flat arrays; an adapter
only builds it from its source (:meth:`LaneGraph.build`, :meth:`LaneGraph.from_lane_map`) and
cuts each scenario's :class:`~teachers.data.formats.scenario.LaneMap` out of it with
:meth:`LaneGraph.crop` (or :meth:`LaneGraph.lanes_near` + :meth:`LaneGraph.select` for many
query points at once). A crop keeps the graph's lane order and removes every reference to a
lane it drops.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from teachers.data.formats.scenario import LaneMap
from teachers.errors import DanglingReferenceError, DuplicateIdError, InvalidValueError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: Above this many lanes (city-wide AV1 maps) an exact query first drops lanes whose bounding
#: box is out of reach; for a per-scenario map that costs more than it saves.
_BBOX_PREFILTER_LANES = 256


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
        flat: ``[R, ...]`` array.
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
    from shapely import STRtree, crosses, linestrings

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
    sizes = np.array([len(c) for c in centerlines_m], np.int64)
    lines = linestrings(np.concatenate([np.asarray(c, np.float64) for c in centerlines_m]),
                        indices=np.repeat(np.arange(count), sizes))
    # Pairs whose boxes meet, each once (crossing is symmetric), related ones dropped; then
    # the exact test on what is left (STRtree's own predicate query tests every pair twice).
    left, right = STRtree(lines).query(lines)
    pairs = [(a, b) for a, b in zip(left.tolist(), right.tolist(), strict=True)
             if a < b and b not in related[a]]
    if pairs:
        first, second = np.array(pairs, np.int64).T
        crossing = crosses(lines[first], lines[second])
        flagged[first[crossing]] = flagged[second[crossing]] = True
    return flagged


def _segment_ranges(offsets: np.ndarray, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Flat indices of the elements of the chosen ranges, and the new offsets.
    lengths = offsets[chosen + 1] - offsets[chosen]
    new_offsets = np.zeros(len(chosen) + 1, np.int64)
    np.cumsum(lengths, out=new_offsets[1:])
    flat = np.arange(new_offsets[-1], dtype=np.int64)
    flat += np.repeat(offsets[chosen] - new_offsets[:-1], lengths)
    return flat, new_offsets


def densify(lines: list[np.ndarray], spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every <= ``spacing_m`` along each polyline, and the polyline of each point.

    Args:
        lines: ``L`` arrays ``[P_l, 2]`` float64, ``P_l >= 2``, metres.
        spacing_m: Largest gap between consecutive points, metres.

    Returns:
        ``([Q, 2]`` float64 points, ``[Q]`` int64 line index per point``)``; every vertex of a
        line is among its points.
    """
    points, owners = [], []
    for index, line in enumerate(lines):
        seg = np.diff(line, axis=0)
        pieces = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing_m))
        parts = [line[:1]]
        for start, delta, count in zip(line[:-1], seg, pieces.astype(np.int64), strict=True):
            frac = np.arange(1, count + 1, dtype=np.float64)[:, None] / count
            parts.append(start + frac * delta)
        dense = np.concatenate(parts)
        points.append(dense)
        owners.append(np.full(len(dense), index, np.int64))
    return np.concatenate(points), np.concatenate(owners)


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """Every lane of one map as flat arrays: ``L`` lanes, ``P`` centerline vertices.

    Attributes:
        where: The map (file, scenario or network), for messages.
        lane_ids: ``[L]`` int64, unique.
        source_lane_ids: ``L`` strings, the source's own lane ids.
        points_m: ``[P, 2]`` float64 centerline vertices, metres, in travel order, lanes back
            to back.
        point_offsets: ``[L + 1]`` int64; lane ``l`` owns ``points_m[o[l]:o[l + 1]]``, >= 2.
        succ_owner: ``[E_s]`` int64 graph index of the lane holding each successor reference.
        succ_target: ``[E_s]`` int64 graph index of the successor; sorted by owner, each
            owner's references in the source's order.
        pred_owner: ``[E_p]`` int64, as ``succ_owner`` for predecessors.
        pred_target: ``[E_p]`` int64, as ``succ_target`` for predecessors.
        left_index: ``[L]`` int64 graph index of the left neighbour, -1 where none.
        right_index: ``[L]`` int64 graph index of the right neighbour, -1 where none.
        is_intersection: ``[L]`` bool, the lane is part of a junction.
        external_refs_pruned: Successor/predecessor references to lanes outside the map that
            :meth:`build` dropped.
        query_spacing_m: How :meth:`lanes_near` measures. None: a lane is near a point when
            its centerline passes within the radius (exact point-to-segment distance). A
            spacing: when a point of its centerline, densified to at most this spacing, lies
            within the radius plus half the spacing (a k-d tree, for many queries at once).
    """

    where: str
    lane_ids: np.ndarray
    source_lane_ids: list[str]
    points_m: np.ndarray
    point_offsets: np.ndarray
    succ_owner: np.ndarray
    succ_target: np.ndarray
    pred_owner: np.ndarray
    pred_target: np.ndarray
    left_index: np.ndarray
    right_index: np.ndarray
    is_intersection: np.ndarray
    external_refs_pruned: int = 0
    query_spacing_m: float | None = None

    @staticmethod
    def build(
        where: str,
        lane_ids: np.ndarray,
        points_m: np.ndarray,
        point_counts: np.ndarray,
        successors: np.ndarray,
        successor_counts: np.ndarray,
        predecessors: np.ndarray,
        predecessor_counts: np.ndarray,
        left_neighbor: np.ndarray,
        right_neighbor: np.ndarray,
        is_intersection: np.ndarray,
        source_lane_ids: list[str] | None = None,
        query_spacing_m: float | None = None,
    ) -> LaneGraph:
        """Check a map's lanes and index their references.

        Args:
            where: The map file (and scenario), for messages.
            lane_ids: ``[L]`` int64.
            points_m: ``[P, 2]`` float64 centerline vertices, lanes back to back.
            point_counts: ``[L]`` int64 vertices per lane.
            successors: ``[E_s]`` int64 lane ids, lanes back to back.
            successor_counts: ``[L]`` int64 successors per lane.
            predecessors: ``[E_p]`` int64 lane ids, lanes back to back.
            predecessor_counts: ``[L]`` int64 predecessors per lane.
            left_neighbor: ``[L]`` int64 lane id, -1 where none.
            right_neighbor: ``[L]`` int64 lane id, -1 where none.
            is_intersection: ``[L]`` bool.
            source_lane_ids: ``L`` source ids; the lane ids as text where None.
            query_spacing_m: See the class attribute.

        Returns:
            The graph; successor/predecessor references to lanes outside it are dropped and
            counted in ``external_refs_pruned``.

        Raises:
            DuplicateIdError: Two lanes share an id.
            InvalidValueError: A centerline has fewer than 2 points or a NaN/inf coordinate.
            DanglingReferenceError: A left/right neighbour id is not a lane of the map.
        """
        num = len(lane_ids)
        order = np.argsort(lane_ids, kind="stable")
        sorted_ids = lane_ids[order]
        if num > 1 and np.any(sorted_ids[1:] == sorted_ids[:-1]):
            dup = int(sorted_ids[1:][sorted_ids[1:] == sorted_ids[:-1]][0])
            raise DuplicateIdError(f"{where}: lane id {dup} occurs more than once, expected "
                                   "unique lane ids")
        if np.any(point_counts < 2):
            lane = int(lane_ids[np.argmax(point_counts < 2)])
            raise InvalidValueError(f"{where}: lane {lane} centerline has "
                                    f"{int(point_counts[point_counts < 2][0])} point(s), "
                                    "expected at least 2")
        finite = np.isfinite(points_m).all(axis=1)
        if not finite.all():
            lane = int(np.repeat(lane_ids, point_counts)[np.argmin(finite)])
            raise InvalidValueError(f"{where}: lane {lane} centerline holds NaN or inf, "
                                    "expected finite coordinates")

        def index_of(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            pos = np.minimum(np.searchsorted(sorted_ids, ids), max(num - 1, 0))
            found = sorted_ids[pos] == ids if num else np.zeros(len(ids), np.bool_)
            return order[pos] if num else pos, found

        pruned = 0
        edges = []
        for refs, counts in ((successors, successor_counts),
                             (predecessors, predecessor_counts)):
            owner = np.repeat(np.arange(num, dtype=np.int64), counts)
            target, found = index_of(refs)
            pruned += int(np.count_nonzero(~found))
            edges.append((owner[found], target[found].astype(np.int64)))
        sides = []
        for side, neighbor in (("left", left_neighbor), ("right", right_neighbor)):
            target, found = index_of(neighbor)
            missing = (neighbor >= 0) & ~found
            if missing.any():
                lane = int(lane_ids[np.argmax(missing)])
                raise DanglingReferenceError(
                    f"{where}: lane {lane} has {side} neighbour "
                    f"{int(neighbor[np.argmax(missing)])}, which is not a lane of the map file "
                    "(expected a lane id of the file or null)")
            sides.append(np.where(neighbor >= 0, target, -1).astype(np.int64))
        offsets = np.zeros(num + 1, np.int64)
        np.cumsum(point_counts, out=offsets[1:])
        lane_ids = lane_ids.astype(np.int64, copy=False)
        return LaneGraph(
            where=where,
            lane_ids=lane_ids,
            source_lane_ids=(source_lane_ids if source_lane_ids is not None
                             else [str(i) for i in lane_ids.tolist()]),
            points_m=points_m,
            point_offsets=offsets,
            succ_owner=edges[0][0],
            succ_target=edges[0][1],
            pred_owner=edges[1][0],
            pred_target=edges[1][1],
            left_index=sides[0],
            right_index=sides[1],
            is_intersection=is_intersection.astype(np.bool_, copy=False),
            external_refs_pruned=pruned,
            query_spacing_m=query_spacing_m,
        )

    @staticmethod
    def from_lane_map(lanes: LaneMap, where: str,
                      query_spacing_m: float | None = None) -> LaneGraph:
        """The graph of a whole lane map (every reference resolving, see ``LaneMap.validate``).

        Args:
            lanes: Every lane of the map.
            where: The map, for messages.
            query_spacing_m: See the class attribute.
        """
        def flat(arrays: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
            return np.concatenate(arrays) if arrays else empty

        def counts(arrays: list[np.ndarray]) -> np.ndarray:
            return np.array([len(a) for a in arrays], np.int64)

        no_refs = np.zeros(0, np.int64)
        return LaneGraph.build(
            where, lanes.lane_ids, flat(lanes.centerlines_m, np.zeros((0, 2), np.float64)),
            counts(lanes.centerlines_m), flat(lanes.successors, no_refs),
            counts(lanes.successors), flat(lanes.predecessors, no_refs),
            counts(lanes.predecessors), lanes.left_neighbor, lanes.right_neighbor,
            lanes.is_intersection, source_lane_ids=list(lanes.source_lane_ids),
            query_spacing_m=query_spacing_m)

    @property
    def num_lanes(self) -> int:
        """Number of lanes L."""
        return int(self.lane_ids.shape[0])

    @cached_property
    def centerlines_m(self) -> list[np.ndarray]:
        """``L`` views ``[P_l, 2]`` into :attr:`points_m`, one per lane."""
        return split_ranges(self.points_m, self.point_offsets)

    @cached_property
    def _bbox_m(self) -> np.ndarray:
        # [L, 4] min_x, min_y, max_x, max_y: a cheap prefilter for city-wide maps.
        starts = self.point_offsets[:-1]
        lo = np.minimum.reduceat(self.points_m, starts, axis=0)
        hi = np.maximum.reduceat(self.points_m, starts, axis=0)
        return np.concatenate([lo, hi], axis=1)

    @cached_property
    def _dense_index(self) -> tuple[cKDTree, np.ndarray]:
        # k-d tree over the densified centerlines, and the lane of each of its points.
        from scipy.spatial import cKDTree

        assert self.query_spacing_m is not None
        points, owners = densify(self.centerlines_m, self.query_spacing_m)
        return cKDTree(points), owners

    def _near_exact(self, center_xy_m: np.ndarray, radius_m: float) -> np.ndarray:
        if self.num_lanes > _BBOX_PREFILTER_LANES:
            box = self._bbox_m
            gap = np.maximum(np.maximum(box[:, :2] - center_xy_m, center_xy_m - box[:, 2:]), 0.0)
            candidates = np.flatnonzero(np.hypot(gap[:, 0], gap[:, 1]) <= radius_m)
        else:
            # Every lane a candidate: measure the stored polylines in place, no gather.
            dist = polyline_distances_m(self.points_m, self.point_offsets, center_xy_m)
            return np.flatnonzero(dist <= radius_m)
        keep = np.zeros(self.num_lanes, np.bool_)
        if len(candidates):
            flat, offsets = _segment_ranges(self.point_offsets, candidates)
            dist = polyline_distances_m(self.points_m[flat], offsets, center_xy_m)
            keep[candidates[dist <= radius_m]] = True
        return np.flatnonzero(keep)

    def lanes_near(self, centers_m: np.ndarray, radius_m: float) -> list[np.ndarray]:
        """The lanes near each of ``Q`` points (see :attr:`query_spacing_m`).

        Args:
            centers_m: ``[Q, 2]`` float64 query points, metres.
            radius_m: Distance threshold, metres.

        Returns:
            ``Q`` ascending int64 arrays of graph indices (positions, not lane ids).
        """
        centers_m = np.asarray(centers_m, np.float64)
        if self.num_lanes == 0:
            return [np.zeros(0, np.int64) for _ in range(len(centers_m))]
        if self.query_spacing_m is None:
            return [self._near_exact(center, radius_m) for center in centers_m]
        tree, owners = self._dense_index
        hits = tree.query_ball_point(centers_m, radius_m + 0.5 * self.query_spacing_m)
        return [np.unique(owners[np.asarray(h, np.int64)]) for h in hits]

    def select(self, indices: np.ndarray) -> LaneMap:
        """The lane map of some lanes, references to the others removed.

        Args:
            indices: Ascending, unique int64 graph indices.

        Returns:
            The lanes in graph order.
        """
        if len(indices) == 0:
            return LaneMap.empty()
        keep = np.zeros(self.num_lanes, np.bool_)
        keep[indices] = True
        chosen = indices.tolist()
        lines = self.centerlines_m
        return LaneMap(
            lane_ids=self.lane_ids[indices],
            source_lane_ids=[self.source_lane_ids[i] for i in chosen],
            centerlines_m=[lines[i] for i in chosen],
            successors=kept_references(keep, self.succ_owner, self.succ_target, self.lane_ids),
            predecessors=kept_references(keep, self.pred_owner, self.pred_target, self.lane_ids),
            left_neighbor=kept_neighbors(keep, self.left_index, self.lane_ids),
            right_neighbor=kept_neighbors(keep, self.right_index, self.lane_ids),
            is_intersection=self.is_intersection[indices],
        )

    def crop(self, center_xy_m: np.ndarray, radius_m: float) -> LaneMap:
        """The lanes near one point (the focal agent's last observed position).

        Args:
            center_xy_m: ``[2]`` float64, metres.
            radius_m: Distance threshold, metres (see :attr:`query_spacing_m`).

        Returns:
            The cropped lane map, lanes in graph order.
        """
        return self.select(self.lanes_near(np.asarray(center_xy_m)[None, :], radius_m)[0])

    def lane_map(self) -> LaneMap:
        """Every lane of the graph as one lane map."""
        return self.select(np.arange(self.num_lanes, dtype=np.int64))
