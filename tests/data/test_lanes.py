"""Junction lanes from the lane graph's geometry: hand-drawn graphs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from teachers.data.view.lanes import junction_lanes


def _line(*points: tuple[float, float]) -> np.ndarray:
    return np.asarray(points, np.float64)


def _flags(lines: dict[int, np.ndarray], succ: dict[int, list[int]] | None = None,
           neighbors: dict[int, list[int]] | None = None) -> list[int]:
    """Ids of the flagged lanes; predecessors are derived from ``succ``."""
    succ = succ or {}
    neighbors = neighbors or {}
    ids = sorted(lines)
    pred: dict[int, list[int]] = {i: [] for i in ids}
    for a, bs in succ.items():
        for b in bs:
            pred[b].append(a)
    flags = junction_lanes(np.array(ids, np.int64), [lines[i] for i in ids],
                           [np.array(succ.get(i, []), np.int64) for i in ids],
                           [np.array(pred[i], np.int64) for i in ids],
                           [np.array(neighbors.get(i, []), np.int64) for i in ids])
    return [i for i, f in zip(ids, flags.tolist(), strict=True) if f]


def test_a_straight_chain_is_no_junction() -> None:
    lines = {1: _line((0, 0), (10, 0)), 2: _line((10, 0), (20, 0)), 3: _line((20, 0), (30, 0))}
    assert _flags(lines, {1: [2], 2: [3]}) == []


def test_parallel_neighbours_are_no_junction() -> None:
    lines = {1: _line((0, 0), (30, 0)), 2: _line((0, 3.5), (30, 3.5))}
    assert _flags(lines, neighbors={1: [2], 2: [1]}) == []


def test_a_fork_flags_its_branches() -> None:
    # 1 -> {2 straight, 3 right turn}: three lanes meet at (10, 0)
    lines = {1: _line((0, 0), (10, 0)), 2: _line((10, 0), (20, 0)),
             3: _line((10, 0), (15, -2), (17, -8))}
    assert _flags(lines, {1: [2, 3]}) == [2, 3]


def test_a_merge_flags_the_merging_lanes() -> None:
    lines = {1: _line((0, 0), (10, 0)), 2: _line((0, -4), (10, 0)), 3: _line((10, 0), (30, 0))}
    assert _flags(lines, {1: [3], 2: [3]}) == [1, 2]


def test_crossing_paths_are_flagged_touching_ends_are_not() -> None:
    # 1 west->east and 2 south->north cross at (5, 0); 3 only touches 1's end point
    lines = {1: _line((0, 0), (10, 0)), 2: _line((5, -5), (5, 5)), 3: _line((10, 0), (10, 8))}
    assert _flags(lines) == [1, 2]


def test_crossing_an_own_neighbour_or_successor_is_not_a_junction() -> None:
    # a drawn lane change: 2 is 1's neighbour and their centerlines cross
    lines = {1: _line((0, 0), (20, 0)), 2: _line((0, -2), (20, 2))}
    assert _flags(lines, neighbors={1: [2]}) == []


@pytest.mark.parametrize("count", [0, 1])
def test_tiny_maps(count: int) -> None:
    lines = {i + 1: _line((0, i), (10, i)) for i in range(count)}
    assert _flags(lines) == []


def test_real_lankershim_has_junctions_us101_has_none(ngsim_dir: Path) -> None:
    from teachers.data.sources.commonroad.reader import read_commonroad_file

    lanker = read_commonroad_file(ngsim_dir / "USA_Lanker-1_10_T-1.xml").lanes.lane_map()
    us101 = read_commonroad_file(ngsim_dir / "USA_US101-22_1_T-1.xml").lanes.lane_map()
    assert 0 < lanker.is_intersection.sum() < len(lanker.lane_ids)
    assert us101.is_intersection.sum() == 0
