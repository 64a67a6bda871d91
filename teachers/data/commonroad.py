"""CommonRoad XML adapter (format 2018b and 2020a): lanelets + obstacles -> forecasting windows.

Files are read by ``commonroad-io``, which handles both XML versions: 2018b keeps every obstacle
in an ``obstacle`` element with a ``role`` child, 2020a splits them into ``dynamicObstacle`` /
``staticObstacle`` elements. ``CommonRoadFileReader.open()`` is ``XMLFileReader(path).open()``;
we use that reader with its one parsing hook (``_parse_file``) handed the tree we parsed with
:mod:`xml.etree` and checked first, so each file is parsed once. The checks exist because the
library is lenient where this package must not be:

* it fills a missing initial position, orientation or velocity with 0 (we raise);
* it keeps the first of two lanelets sharing an id with only a warning (we raise);
* it computes a centerline as the point-wise mean of the bounds and fails on bounds with
  different point counts (we resample both bounds to the larger count by arc length first);
* its own failures are bare ``Exception``/``AssertionError``/``AttributeError``s that name
  neither file nor element; on such a failure the file is diagnosed element by element and the
  first bad lanelet or obstacle is named.

Per file, ``L`` lanelets become a :class:`~teachers.data.schema.LaneMap` (centerline = mean of
left and right bound; successors, predecessors; a left/right neighbour only where it drives in
the same direction; ``is_intersection`` from the 2020a lanelet type ``intersection`` or an
``intersection`` element; in files with neither, such as every 2018b file, derived from the
geometry by :func:`~teachers.data.lanes.junction_lanes`: forks, merges and crossing
centerlines). Dynamic obstacles become
tracks over the file's steps: position, orientation as heading, ``velocity`` (a speed in the
state types recorded data uses) times the heading's unit vector as ``vx, vy``; static
obstacles carry no track and are skipped.

Windows. A focal-type obstacle (see :data:`FOCAL_OBJECT_TYPES`) valid on ``W = M + T + extra``
consecutive steps gives a window starting at the first step of each of its valid runs and every
``stride_steps`` after it while the window fits the run: a run of ``R >= W`` steps gives
``(R - W) // stride + 1`` windows. Other agents are kept when valid at any history step of
the window; tracks are cropped to the window, focal agent first, then by obstacle id. Lanes
are those whose centerline passes within ``lane_radius_m`` of the focal agent's last observed
position; references to lanes cropped away are dropped, while a reference that does not
resolve within the whole file is a :class:`DanglingReferenceError`.

Splits. Files that share site and map number (``USA_US101-22`` of ``USA_US101-22_1_T-1.xml``)
cut overlapping time windows of one recording, so train/val/test is split by that *group*: the
sorted groups of all inputs are permuted with ``split_seed``, the first
``round(val_fraction * groups)`` are validation, the next ``round(test_fraction * groups)`` are
test (held out from every choice) and the rest train (at least one group in each split whose
fraction is in (0, 1), where there are enough groups). The assignment depends on the set of
input groups and is stored in the config.

A file without any dynamic obstacle of a focal type is an :class:`EmptyInputError`. A file
whose vehicles are all shorter than a window gives no windows, which is common in real data
(45 of the 137 NGSIM files): it is counted in :attr:`CommonRoadAdapter.stats`, and an import
that gives no window at all is a :class:`TrackTooShortError`.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import logging
import math
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from teachers.data.base import SourceAdapter
from teachers.data.lanes import (
    junction_lanes,
    kept_neighbors,
    kept_references,
    polyline_distances_m,
)
from teachers.data.schema import (
    MAX_ABS_HEADING_RAD,
    OBJECT_TYPES,
    LaneMap,
    Scenario,
    check_coordinates_m,
)
from teachers.data.timing import check_time_step, implied_time_step_s, resample_tracks
from teachers.errors import (
    ConfigError,
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingElementError,
    TrackTooShortError,
    UnsupportedVersionError,
)

logger = logging.getLogger(__name__)

#: CommonRoad XML versions this adapter reads (through commonroad-io).
SUPPORTED_VERSIONS: tuple[str, ...] = ("2018b", "2020a")

#: CommonRoad obstacle type -> :data:`teachers.data.schema.OBJECT_TYPES`.
COMMONROAD_OBJECT_TYPES: dict[str, str] = {
    "car": "vehicle",
    "taxi": "vehicle",
    "priorityVehicle": "vehicle",
    "truck": "truck",
    "bus": "bus",
    "motorcycle": "motorcyclist",
    "bicycle": "cyclist",
    "pedestrian": "pedestrian",
    "parkedVehicle": "static",
    "constructionZone": "static",
    "roadBoundary": "static",
    "building": "static",
    "pillar": "static",
    "median_strip": "static",
    "train": "unknown",
    "unknown": "unknown",
}

#: Object types that can be the focal agent of a window ("every vehicle").
FOCAL_OBJECT_TYPES: tuple[str, ...] = ("vehicle", "bus", "truck", "motorcyclist")

_OBSTACLE_TAGS = {"2018b": ("obstacle",),
                  "2020a": ("dynamicObstacle", "staticObstacle", "environmentObstacle",
                            "phantomObstacle")}
_STATE_TAGS_REQUIRED = ("time", "position", "orientation", "velocity")


class Split(enum.Enum):
    """Which files an import converts."""

    ALL = "all"
    TRAIN = "train"
    VAL = "val"
    TEST = "test"


@dataclass(frozen=True)
class CommonRoadConfig:
    """Settings of the CommonRoad import; every field changes the output.

    Attributes:
        history_steps: M, observed steps per window.
        future_steps: T, steps to predict.
        extra_steps: Steps after M + T, so that windows shifted by s <= extra keep ground truth.
        stride_steps: Steps between the starts of consecutive windows of one vehicle.
        lane_radius_m: Keep lanes whose centerline passes this close to the focal agent's last
            observed position, metres.
        split: Which group split to convert.
        val_fraction: Fraction of groups that form the validation split, in [0, 1].
        test_fraction: Fraction of groups that form the held-out test split, in [0, 1]
            (0: no test split, the assignment made before test splits existed).
        split_seed: Seed of the group permutation.
        focal_types: Object types that can be focal (entries of ``OBJECT_TYPES``).
        time_step_s: Override of every file's stated ``timeStepSize``, seconds (0: the
            file's own, after checking it against the recorded motion, see
            :mod:`teachers.data.timing`).
        sample_rate_hz: Rate of the shard set; a file recorded at another rate is resampled
            to it (a coarser one is refused), so M, T and the stride are steps of this rate.
    """

    history_steps: int = 20
    future_steps: int = 30
    extra_steps: int = 5
    stride_steps: int = 10
    lane_radius_m: float = 80.0
    split: Split = Split.ALL
    val_fraction: float = 0.2
    test_fraction: float = 0.0
    split_seed: int = 0
    focal_types: tuple[str, ...] = FOCAL_OBJECT_TYPES
    time_step_s: float = 0.0
    sample_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        for name, low in (("history_steps", 1), ("future_steps", 1), ("extra_steps", 0),
                          ("stride_steps", 1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ConfigError(f"commonroad config: {name}={value!r}, expected an int >= {low}")
        if not math.isfinite(self.lane_radius_m) or self.lane_radius_m <= 0:
            raise ConfigError(f"commonroad config: lane_radius_m={self.lane_radius_m}, expected "
                              "a finite number > 0")
        if not 0.0 <= self.val_fraction <= 1.0:
            raise ConfigError(f"commonroad config: val_fraction={self.val_fraction}, expected a "
                              "number in [0, 1]")
        if not 0.0 <= self.test_fraction <= 1.0 - self.val_fraction:
            raise ConfigError(f"commonroad config: test_fraction={self.test_fraction}, expected "
                              f"a number in [0, 1 - val_fraction={1.0 - self.val_fraction:g}]")
        if not isinstance(self.split, Split):
            raise ConfigError(f"commonroad config: split={self.split!r}, expected one of "
                              f"{[s.value for s in Split]}")
        if not (math.isfinite(self.time_step_s) and 0.0 <= self.time_step_s <= 10.0):
            raise ConfigError(f"commonroad config: time_step_s={self.time_step_s}, expected 0 "
                              "(the file's) or a time step in (0, 10] seconds")
        if not (math.isfinite(self.sample_rate_hz) and 0.1 <= self.sample_rate_hz <= 1000.0):
            raise ConfigError(f"commonroad config: sample_rate_hz={self.sample_rate_hz}, "
                              "expected a rate in [0.1, 1000] Hz")
        unknown = sorted(set(self.focal_types) - set(OBJECT_TYPES))
        if unknown or not self.focal_types:
            raise ConfigError(f"commonroad config: focal_types={self.focal_types}, expected a "
                              f"non-empty subset of {OBJECT_TYPES}")

    @property
    def window_steps(self) -> int:
        """W = M + T + extra, the steps of every window."""
        return self.history_steps + self.future_steps + self.extra_steps


# ----------------------------------------------------------------------------- pure helpers


def file_group(path: Path) -> str:
    """Site and map number of a CommonRoad file: its stem up to the second underscore.

    ``USA_US101-22_1_T-1.xml`` -> ``USA_US101-22``; a stem with fewer underscores is its own
    group.
    """
    return "_".join(path.stem.split("_")[:2])


def assign_groups(groups: Iterable[str], val_fraction: float, seed: int,
                  test_fraction: float = 0.0) -> dict[str, Split]:
    """Deterministic train/val/test assignment of groups.

    The sorted groups are permuted with ``seed``; the first ``round(val_fraction * G)`` are
    validation, the next ``round(test_fraction * G)`` test, the rest train. The validation
    groups do not depend on ``test_fraction``.

    Args:
        groups: Group names (repeats are ignored; the order does not matter).
        val_fraction: Fraction of groups that go to validation, in [0, 1].
        seed: Seed of the permutation of the sorted groups.
        test_fraction: Fraction of groups that go to test, in [0, 1 - val_fraction].

    Returns:
        Group -> ``Split.TRAIN``, ``Split.VAL`` or ``Split.TEST``. Each split whose fraction is
        in (0, 1) gets at least one group, and train keeps one, where there are enough groups.
    """
    ordered = sorted(set(groups))
    count = len(ordered)
    num_val = int(round(val_fraction * count))
    if 0.0 < val_fraction < 1.0 and count >= 2:
        num_val = min(max(num_val, 1), count - 1)
    num_test = int(round(test_fraction * count))
    if 0.0 < test_fraction < 1.0 and count - num_val >= 2:
        num_test = min(max(num_test, 1), count - num_val - 1)
    num_test = min(num_test, count - num_val)
    order = np.random.default_rng(seed).permutation(count).tolist()
    val = {ordered[i] for i in order[:num_val]}
    test = {ordered[i] for i in order[num_val:num_val + num_test]}
    return {g: Split.VAL if g in val else Split.TEST if g in test else Split.TRAIN
            for g in ordered}


def window_starts(valid: np.ndarray, window_steps: int, stride_steps: int) -> np.ndarray:
    """Start indices of the windows of one track.

    Args:
        valid: ``[S]`` bool observation mask.
        window_steps: W, steps every window needs, all valid.
        stride_steps: Steps between consecutive starts within one valid run.

    Returns:
        ``[K]`` int64 indices into ``valid``, ascending; each run of ``R >= W`` valid steps
        starting at ``a`` contributes ``a, a + stride, ...`` while the window fits the run.
    """
    padded = np.concatenate([[False], np.asarray(valid, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts: list[np.ndarray] = []
    for run_start, run_end in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        if run_end - run_start >= window_steps:
            starts.append(np.arange(run_start, run_end - window_steps + 1, stride_steps))
    return np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, np.int64)


def resample_polyline(points_m: np.ndarray, num_points: int) -> np.ndarray:
    """Resample a polyline to ``num_points`` vertices evenly spaced by arc length.

    Args:
        points_m: ``[P, 2]`` float64 vertices, ``P >= 2``.
        num_points: Vertices of the result, >= 2.

    Returns:
        ``[num_points, 2]`` float64; first and last vertex are kept.
    """
    seg = np.hypot(*np.diff(points_m, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0.0:
        return np.repeat(points_m[:1], num_points, axis=0)
    target = np.linspace(0.0, arc[-1], num_points)
    return np.stack([np.interp(target, arc, points_m[:, 0]),
                     np.interp(target, arc, points_m[:, 1])], axis=1)


def _wrap_angle_rad(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


# ----------------------------------------------------------------------------- one file


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """Every lanelet of one file, ``L`` lanes, with references as index arrays for fast crops.

    Attributes:
        lanes: The full lane map of the file (validated: every reference resolves).
        points_m: ``[P, 2]`` float64 centerline vertices of all lanes back to back.
        offsets: ``[L + 1]`` int64 vertex offsets of each lane into ``points_m``.
        succ_owner: ``[E_s]`` int64 index of the lane holding each successor reference.
        succ_target: ``[E_s]`` int64 index of the successor; sorted by owner.
        pred_owner: ``[E_p]`` int64, as ``succ_owner`` for predecessors.
        pred_target: ``[E_p]`` int64, as ``succ_target`` for predecessors.
        left_index: ``[L]`` int64 index of the same-direction left neighbour, -1 where none.
        right_index: ``[L]`` int64 index of the same-direction right neighbour, -1 where none.
    """

    lanes: LaneMap
    points_m: np.ndarray
    offsets: np.ndarray
    succ_owner: np.ndarray
    succ_target: np.ndarray
    pred_owner: np.ndarray
    pred_target: np.ndarray
    left_index: np.ndarray
    right_index: np.ndarray

    @staticmethod
    def build(lanes: LaneMap) -> LaneGraph:
        """Index a validated lane map (every reference resolves)."""
        index = {lane_id: i for i, lane_id in enumerate(lanes.lane_ids.tolist())}
        lengths = np.array([len(c) for c in lanes.centerlines_m], np.int64)
        offsets = np.zeros(len(lengths) + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        points = (np.concatenate(lanes.centerlines_m) if lanes.num_lanes
                  else np.zeros((0, 2), np.float64))

        def edges(refs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
            owner = [i for i, r in enumerate(refs) for _ in range(len(r))]
            target = [index[t] for r in refs for t in r.tolist()]
            return np.array(owner, np.int64), np.array(target, np.int64)

        def neighbor(ids: np.ndarray) -> np.ndarray:
            return np.array([index[r] if r >= 0 else -1 for r in ids.tolist()], np.int64)

        succ_owner, succ_target = edges(lanes.successors)
        pred_owner, pred_target = edges(lanes.predecessors)
        return LaneGraph(lanes=lanes, points_m=points, offsets=offsets,
                         succ_owner=succ_owner, succ_target=succ_target,
                         pred_owner=pred_owner, pred_target=pred_target,
                         left_index=neighbor(lanes.left_neighbor),
                         right_index=neighbor(lanes.right_neighbor))

    def crop(self, center_xy_m: np.ndarray, radius_m: float) -> LaneMap:
        """The lanes passing within ``radius_m`` of a point; references to others removed.

        Args:
            center_xy_m: ``[2]`` float64 query point, metres.
            radius_m: Distance threshold, metres.

        Returns:
            The cropped lane map, lanes in file order.
        """
        full = self.lanes
        if full.num_lanes == 0:
            return LaneMap.empty()
        keep = polyline_distances_m(self.points_m, self.offsets, center_xy_m) <= radius_m
        kept = np.flatnonzero(keep)
        kept_list = kept.tolist()
        return LaneMap(
            lane_ids=full.lane_ids[kept],
            source_lane_ids=[full.source_lane_ids[i] for i in kept_list],
            centerlines_m=[full.centerlines_m[i] for i in kept_list],
            successors=kept_references(keep, self.succ_owner, self.succ_target, full.lane_ids),
            predecessors=kept_references(keep, self.pred_owner, self.pred_target, full.lane_ids),
            left_neighbor=kept_neighbors(keep, self.left_index, full.lane_ids),
            right_neighbor=kept_neighbors(keep, self.right_index, full.lane_ids),
            is_intersection=full.is_intersection[kept],
        )


@dataclass(frozen=True, eq=False)
class CommonRoadFile:
    """The tracks and lanes of one CommonRoad file: ``N`` dynamic obstacles over ``S`` steps.

    Step ``k`` of the arrays is the file's time step ``first_step + k``.

    Attributes:
        path: The file, as given.
        version: Its ``commonRoadVersion``.
        benchmark_id: Its ``benchmarkID`` attribute ("" where absent).
        dt_s: Its ``timeStepSize``, seconds.
        first_step: Time step of array index 0.
        obstacle_ids: ``[N]`` int64, ascending.
        object_types: ``N`` entries of :data:`OBJECT_TYPES`.
        xy_m: ``[N, S, 2]`` float64 positions, metres, 0 where invalid.
        heading_rad: ``[N, S]`` float32 in [-pi, pi), 0 where invalid.
        velocity_mps: ``[N, S, 2]`` float32, 0 where invalid.
        valid: ``[N, S]`` bool.
        lanes: Every lanelet of the file.
        file_steps_per_step: File time steps per array step (1 unless resampled).
        library_messages: What commonroad-io warned while reading the file (logged at DEBUG
            level, not printed).
    """

    path: Path
    version: str
    benchmark_id: str
    dt_s: float
    first_step: int
    obstacle_ids: np.ndarray
    object_types: list[str]
    xy_m: np.ndarray
    heading_rad: np.ndarray
    velocity_mps: np.ndarray
    valid: np.ndarray
    lanes: LaneGraph
    file_steps_per_step: float = 1.0
    library_messages: tuple[str, ...] = ()


def _parse_xml(data: bytes, path: Path) -> ElementTree.Element:
    try:
        return ElementTree.fromstring(data)
    except ElementTree.ParseError as err:
        line, column = err.position
        raise InputFormatError(f"{path}: malformed or truncated XML at line {line}, column "
                               f"{column} ({err}), expected a complete CommonRoad XML "
                               "document") from err


def _int_attr(elem: ElementTree.Element, path: Path, what: str) -> int:
    text = elem.get("id")
    if text is None:
        raise MissingElementError(f"{path}: a <{elem.tag}> element has no id attribute, "
                                  f"expected an integer {what} id")
    try:
        return int(text)
    except ValueError as err:
        raise InvalidValueError(f"{path}: <{elem.tag}> id {text!r} is not an integer, expected "
                                f"an integer {what} id") from err


def _bound_points(bound: ElementTree.Element, path: Path, lanelet_id: int) -> np.ndarray:
    points = []
    for point in bound.findall("point"):
        x, y = point.find("x"), point.find("y")
        if x is None or y is None:
            raise MissingElementError(f"{path}: lanelet {lanelet_id} <{bound.tag}> has a point "
                                      "without <x> or <y>, expected both")
        try:
            points.append((float(x.text or ""), float(y.text or "")))
        except ValueError as err:
            raise InvalidValueError(f"{path}: lanelet {lanelet_id} <{bound.tag}> has point "
                                    f"({x.text!r}, {y.text!r}), expected two numbers") from err
    array = np.array(points, np.float64).reshape(-1, 2)
    bad = ~np.isfinite(array).all(axis=1)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: lanelet {lanelet_id} <{bound.tag}> point {k} is "
                                f"({array[k, 0]}, {array[k, 1]}): NaN or infinite, expected "
                                "finite metres")
    return array


def _set_bound_points(bound: ElementTree.Element, points_m: np.ndarray) -> None:
    old = bound.findall("point")
    position = list(bound).index(old[0])
    for point in old:
        bound.remove(point)
    for offset, (x, y) in enumerate(points_m.tolist()):
        point = ElementTree.Element("point")
        ElementTree.SubElement(point, "x").text = repr(x)
        ElementTree.SubElement(point, "y").text = repr(y)
        bound.insert(position + offset, point)


def _check_header(root: ElementTree.Element, path: Path) -> tuple[str, float]:
    if root.tag != "commonRoad":
        raise InputFormatError(f"{path}: root element <{root.tag}>, expected <commonRoad>")
    version = root.get("commonRoadVersion")
    if version not in SUPPORTED_VERSIONS:
        raise UnsupportedVersionError(f"{path}: commonRoadVersion={version!r}, expected one of "
                                      f"{list(SUPPORTED_VERSIONS)}")
    dt_text = root.get("timeStepSize")
    try:
        dt_s = float(dt_text) if dt_text is not None else math.nan
    except ValueError:
        dt_s = math.nan
    if not math.isfinite(dt_s) or dt_s <= 0:
        raise InvalidValueError(f"{path}: timeStepSize={dt_text!r}, expected a finite number "
                                "of seconds > 0")
    return version, dt_s


def _check_tree(root: ElementTree.Element, path: Path, version: str) -> None:
    """The checks commonroad-io skips; resamples bounds of unequal point counts in place."""
    seen: dict[int, str] = {}

    def claim(elem: ElementTree.Element, what: str) -> int:
        ident = _int_attr(elem, path, what)
        if ident in seen:
            raise DuplicateIdError(f"{path}: id {ident} is used twice (by {seen[ident]} and "
                                   f"{what} elements), expected ids unique across lanelets "
                                   "and obstacles")
        seen[ident] = what
        return ident

    for lanelet in root.findall("lanelet"):
        lanelet_id = claim(lanelet, "lanelet")
        bounds = []
        for tag in ("leftBound", "rightBound"):
            bound = lanelet.find(tag)
            if bound is None:
                raise MissingElementError(f"{path}: lanelet {lanelet_id} has no <{tag}>, "
                                          "expected a left and a right bound")
            points = _bound_points(bound, path, lanelet_id)
            if len(points) < 2:
                raise MissingElementError(f"{path}: lanelet {lanelet_id} <{tag}> has "
                                          f"{len(points)} point(s), expected at least 2")
            bounds.append((bound, points))
        (left, left_pts), (right, right_pts) = bounds
        if len(left_pts) != len(right_pts):
            # The centerline is the point-wise mean: pair the bounds by arc length first.
            num = max(len(left_pts), len(right_pts))
            _set_bound_points(left, resample_polyline(left_pts, num))
            _set_bound_points(right, resample_polyline(right_pts, num))
    for tag in _OBSTACLE_TAGS[version]:
        for obstacle in root.findall(tag):
            obstacle_id = claim(obstacle, "obstacle")
            if tag in ("environmentObstacle", "phantomObstacle"):
                continue
            initial = obstacle.find("initialState")
            if initial is None:
                raise MissingElementError(f"{path}: obstacle {obstacle_id} has no "
                                          "<initialState>, expected one")
            is_dynamic = tag == "dynamicObstacle" or (
                tag == "obstacle" and (obstacle.findtext("role") or "").strip() == "dynamic")
            required = _STATE_TAGS_REQUIRED if is_dynamic else ("position",)
            for child in required:
                if initial.find(child) is None:
                    expected = ", ".join(f"<{t}>" for t in required)
                    raise MissingElementError(f"{path}: obstacle {obstacle_id} <initialState> "
                                              f"has no <{child}>, expected {expected}")


def _problem_in_state(state: ElementTree.Element) -> str | None:
    for tag in ("time", "position", "orientation"):
        child = state.find(tag)
        if child is None:
            return f"has no <{tag}>, expected <time>, <position> and <orientation>"
        if tag == "position":
            point = child.find("point")
            if point is None and len(child) == 0:
                return "has an empty <position>, expected a <point> or a shape"
            if point is not None:
                for axis in ("x", "y"):
                    try:
                        float(point.findtext(axis) or "")
                    except ValueError:
                        return f"has position {axis}={point.findtext(axis)!r}, expected a number"
            continue
        exact = child.find("exact")
        texts = ([exact.text] if exact is not None else
                 [child.findtext("intervalStart"), child.findtext("intervalEnd")])
        if any(t is None for t in texts):
            return f"has <{tag}> without <exact> or <intervalStart>/<intervalEnd>"
        try:
            [int(t or "") if tag == "time" else float(t or "") for t in texts]
        except ValueError:
            return f"has <{tag}> {texts}, expected {'integers' if tag == 'time' else 'numbers'}"
    return None


def _diagnose(root: ElementTree.Element, path: Path, version: str) -> InputFormatError | None:
    """The first element commonroad-io cannot read, as a named error; None if none is found."""
    known_types = set(COMMONROAD_OBJECT_TYPES)
    for tag in _OBSTACLE_TAGS[version]:
        for obstacle in root.findall(tag):
            ident = obstacle.get("id")
            where = f"{path}: obstacle {ident}"
            if tag == "obstacle":
                role = (obstacle.findtext("role") or "").strip()
                if role not in ("static", "dynamic"):
                    return InputFormatError(f"{where} has role {role!r}, expected 'static' or "
                                            "'dynamic'")
            obstacle_type = (obstacle.findtext("type") or "").strip()
            if tag in ("obstacle", "dynamicObstacle", "staticObstacle") and (
                    obstacle_type not in known_types):
                return InputFormatError(f"{where} has type {obstacle_type!r}, expected one of "
                                        f"{sorted(known_types)}")
            shape = obstacle.find("shape")
            if tag in ("obstacle", "dynamicObstacle", "staticObstacle") and (
                    shape is None or len(shape) == 0):
                return MissingElementError(f"{where} has no <shape> with a rectangle, circle or "
                                           "polygon, expected one")
            initial = obstacle.find("initialState")
            if initial is not None and (problem := _problem_in_state(initial)):
                return InputFormatError(f"{where} <initialState> {problem}")
            trajectory = obstacle.find("trajectory")
            if trajectory is None:
                continue
            states = trajectory.findall("state")
            if not states:
                return MissingElementError(f"{where} has an empty <trajectory>, expected at "
                                           "least one <state>")
            for index, state in enumerate(states):
                if problem := _problem_in_state(state):
                    return InputFormatError(f"{where} trajectory state {index} {problem}")
    for lanelet in root.findall("lanelet"):
        for ref_tag in ("predecessor", "successor", "adjacentLeft", "adjacentRight"):
            for ref in lanelet.findall(ref_tag):
                if not (ref.get("ref") or "").strip().lstrip("-").isdigit():
                    return InputFormatError(f"{path}: lanelet {lanelet.get('id')} <{ref_tag}> "
                                            f"ref={ref.get('ref')!r}, expected a lanelet id")
    return None


def _open_with_commonroad_io(root: ElementTree.Element, path: Path, version: str) -> Any:
    # Imported here: commonroad-io takes about a second to import, which every CLI call would pay.
    from commonroad.common.reader.file_reader_xml import XMLFileReader

    class _CheckedTreeReader(XMLFileReader):
        # CommonRoadFileReader.open() is XMLFileReader(path).open(), which parses the file in
        # _parse_file; handing it the tree parsed and checked above saves a second parse
        # (a quarter of the read time).
        def _parse_file(self) -> None:
            self._tree = ElementTree.ElementTree(root)

    try:
        with _library_messages() as messages:
            scenario, _ = _CheckedTreeReader(str(path)).open(lanelet_assignment=False)
    except Exception as err:  # commonroad-io raises bare Exception/AssertionError on bad input
        diagnosis = _diagnose(root, path, version)
        if diagnosis is not None:
            raise diagnosis from err
        raise InputFormatError(f"{path}: commonroad-io could not read the file "
                               f"({type(err).__name__}: {err}), expected a valid CommonRoad "
                               f"{version} scenario") from err
    for message in messages:
        logger.debug("%s: commonroad-io: %s", path, message)
    return scenario, messages


@contextlib.contextmanager
def _library_messages() -> Iterator[list[str]]:
    """Collect what commonroad-io warns (``warnings`` and its loggers) instead of printing it.

    Yields:
        The list the messages are appended to (as ``"Category: text"``).
    """
    messages: list[str] = []

    class _Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            messages.append(f"{record.levelname.lower()}: {record.getMessage()}")

    library = logging.getLogger("commonroad")
    handler = _Collect(logging.WARNING)
    old_propagate = library.propagate
    library.addHandler(handler)
    library.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield messages
        messages.extend(f"{w.category.__name__}: {w.message}" for w in caught)
    finally:
        library.removeHandler(handler)
        library.propagate = old_propagate


def _exact(value: Any, what: str) -> float:
    if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
        return float(value)
    raise InvalidValueError(f"{what} is {type(value).__name__} {value!r}, expected an exact "
                            "number (intervals and shapes are not supported)")


def _lane_map(lanelet_network: Any, path: Path) -> LaneMap:
    from commonroad.common.common_lanelet import LaneletType

    lanelets = sorted(lanelet_network.lanelets, key=lambda la: la.lanelet_id)
    known = {la.lanelet_id for la in lanelets}
    in_intersection: set[int] = set()
    for intersection in lanelet_network.intersections:
        for incoming in intersection.incomings:
            for name in ("outgoing_right", "outgoing_straight", "outgoing_left"):
                in_intersection.update(getattr(incoming, name, None) or ())
    for la in lanelets:
        refs = [("successor", r) for r in la.successor] + [
            ("predecessor", r) for r in la.predecessor]
        refs += [(name, r) for name, r in (("adjacentLeft", la.adj_left),
                                           ("adjacentRight", la.adj_right)) if r is not None]
        for name, ref in refs:
            if ref not in known:
                raise DanglingReferenceError(f"{path}: lanelet {la.lanelet_id} <{name}> refers "
                                             f"to lanelet {ref}, which is not in the file")
    missing = sorted(in_intersection - known)
    if missing:
        raise DanglingReferenceError(f"{path}: an <intersection> refers to lanelet {missing[0]}, "
                                     "which is not in the file")
    centerlines = []
    for la in lanelets:
        line = 0.5 * (np.asarray(la.left_vertices, np.float64)
                      + np.asarray(la.right_vertices, np.float64))
        if not np.all(np.isfinite(line)):
            raise InvalidValueError(f"{path}: lanelet {la.lanelet_id} has a NaN or infinite "
                                    "bound coordinate, expected finite metres")
        check_coordinates_m(line, f"{path}: lanelet {la.lanelet_id}")
        centerlines.append(line)
    lane_ids = np.array([la.lanelet_id for la in lanelets], np.int64)
    successors = [np.array(sorted(la.successor), np.int64) for la in lanelets]
    predecessors = [np.array(sorted(la.predecessor), np.int64) for la in lanelets]
    typed = np.array([LaneletType.INTERSECTION in (la.lanelet_type or ())
                      or la.lanelet_id in in_intersection for la in lanelets], bool)
    if not typed.any() and not lanelet_network.intersections:
        # 2018b (and 2020a maps without intersection data): derive it from the geometry
        typed = junction_lanes(lane_ids, centerlines, successors, predecessors, [
            np.array([r for r in (la.adj_left, la.adj_right) if r is not None], np.int64)
            for la in lanelets])
    lanes = LaneMap(
        lane_ids=lane_ids,
        source_lane_ids=[str(la.lanelet_id) for la in lanelets],
        centerlines_m=centerlines,
        successors=successors,
        predecessors=predecessors,
        left_neighbor=np.array([la.adj_left if la.adj_left is not None
                                and la.adj_left_same_direction else -1 for la in lanelets],
                               np.int64),
        right_neighbor=np.array([la.adj_right if la.adj_right is not None
                                 and la.adj_right_same_direction else -1 for la in lanelets],
                                np.int64),
        is_intersection=typed,
    )
    lanes.validate(str(path))
    return lanes


@dataclass
class _Track:
    steps: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    speed_mps: np.ndarray
    velocity_mps: np.ndarray | None


def _track(obstacle: Any, path: Path) -> _Track:
    from commonroad.prediction.prediction import TrajectoryPrediction

    ident = obstacle.obstacle_id
    states = [obstacle.initial_state]
    if isinstance(obstacle.prediction, TrajectoryPrediction):
        states += list(obstacle.prediction.trajectory.state_list)
    num = len(states)
    steps = np.zeros(num, np.int64)
    xy = np.zeros((num, 2), np.float64)
    heading = np.zeros(num, np.float64)
    speed = np.zeros(num, np.float64)
    global_velocity = np.zeros((num, 2), np.float64)
    has_global_velocity = False
    for i, state in enumerate(states):
        where = f"{path}: obstacle {ident} state {i}"
        step = state.time_step
        if not isinstance(step, int | np.integer) or isinstance(step, bool):
            raise InvalidValueError(f"{where}: time step {step!r}, expected an exact integer")
        steps[i] = step
        where = f"{path}: obstacle {ident} at time step {step}"
        position = state.position
        if not isinstance(position, np.ndarray) or position.shape != (2,):
            raise InvalidValueError(f"{where}: position is {type(position).__name__}, expected "
                                    "an exact point")
        xy[i] = position
        velocity = getattr(state, "velocity", None)
        orientation = getattr(state, "orientation", None)
        velocity_y = getattr(state, "velocity_y", None)
        if velocity is None:
            raise MissingElementError(f"{where}: no <velocity>, expected a speed in m/s")
        if orientation is None and velocity_y is not None:
            # Point-mass states carry a world-frame velocity vector instead of an orientation.
            global_velocity[i] = (_exact(velocity, f"{where}: velocity"),
                                  _exact(velocity_y, f"{where}: velocity_y"))
            heading[i] = math.atan2(global_velocity[i, 1], global_velocity[i, 0])
            has_global_velocity = True
            continue
        if orientation is None:
            raise MissingElementError(f"{where}: no <orientation>, expected a heading in rad")
        heading[i] = _exact(orientation, f"{where}: orientation")
        speed[i] = _exact(velocity, f"{where}: velocity")
    for name, values in (("position", xy), ("orientation", heading), ("velocity", speed)):
        bad = ~np.isfinite(values.reshape(num, -1)).all(axis=1)
        if np.any(bad):
            raise InvalidValueError(f"{path}: obstacle {ident} at time step "
                                    f"{int(steps[np.argmax(bad)])}: {name} is NaN or infinite, "
                                    "expected finite values")
    too_far = np.abs(heading) > MAX_ABS_HEADING_RAD
    if np.any(too_far):
        raise InvalidValueError(f"{path}: obstacle {ident} at time step "
                                f"{int(steps[np.argmax(too_far)])}: orientation "
                                f"{float(heading[np.argmax(too_far)]):g} rad, expected radians "
                                f"within +-{MAX_ABS_HEADING_RAD:.4g} (heading_rad; degrees "
                                "given?)")
    order = np.argsort(steps, kind="stable")
    steps = steps[order]
    repeated = np.flatnonzero(np.diff(steps) == 0)
    if len(repeated):
        raise DuplicateIdError(f"{path}: obstacle {ident} has two states at time step "
                               f"{int(steps[repeated[0]])}, expected one state per step")
    return _Track(steps=steps, xy_m=xy[order], heading_rad=heading[order], speed_mps=speed[order],
                  velocity_mps=global_velocity[order] if has_global_velocity else None)


def read_commonroad_file(path: Path, time_step_s: float = 0.0,
                         sample_rate_hz: float = 0.0) -> CommonRoadFile:
    """Read one CommonRoad XML file (2018b or 2020a) into tracks and a lane map.

    Args:
        path: The ``.xml`` file.
        time_step_s: Override of its ``timeStepSize`` (0: the file's, checked against the
            recorded motion by :func:`teachers.data.timing.check_time_step`).
        sample_rate_hz: Resample the tracks to this rate (0: keep the file's).

    Returns:
        The file's dynamic obstacles as step-aligned arrays and its lanelets as a lane graph.

    Raises:
        InputFormatError: Malformed XML or an element commonroad-io cannot read (subclasses:
            :class:`MissingElementError`, :class:`InvalidValueError` for NaN/inf or
            non-numbers, :class:`DuplicateIdError`, :class:`DanglingReferenceError`,
            :class:`UnsupportedVersionError`), naming the file and the element's id;
            :class:`InvalidValueError` also for a ``timeStepSize`` that the motion
            contradicts, or a recording coarser than ``sample_rate_hz``.
        EmptyInputError: The file holds no dynamic obstacle.
    """
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputFormatError(f"{path}: cannot read the file ({err})") from err
    root = _parse_xml(data, path)
    version, dt_s = _check_header(root, path)
    _check_tree(root, path, version)
    scenario, messages = _open_with_commonroad_io(root, path, version)
    lanes = _lane_map(scenario.lanelet_network, path)

    obstacles = sorted(scenario.dynamic_obstacles, key=lambda o: o.obstacle_id)
    if not obstacles:
        raise EmptyInputError(f"{path}: no dynamic obstacles, expected at least one vehicle "
                              "track")
    object_types = []
    for obstacle in obstacles:
        kind = obstacle.obstacle_type.value
        if kind not in COMMONROAD_OBJECT_TYPES:
            raise InputFormatError(f"{path}: obstacle {obstacle.obstacle_id} has type {kind!r}, "
                                   f"expected one of {sorted(COMMONROAD_OBJECT_TYPES)}")
        object_types.append(COMMONROAD_OBJECT_TYPES[kind])
    tracks = [_track(obstacle, path) for obstacle in obstacles]
    first = min(int(t.steps[0]) for t in tracks)
    num_steps = max(int(t.steps[-1]) for t in tracks) - first + 1
    num = len(tracks)
    xy = np.zeros((num, num_steps, 2), np.float64)
    heading = np.zeros((num, num_steps), np.float64)
    velocity = np.zeros((num, num_steps, 2), np.float64)
    valid = np.zeros((num, num_steps), bool)
    for i, t in enumerate(tracks):
        cols = t.steps - first
        xy[i, cols] = t.xy_m
        heading[i, cols] = t.heading_rad
        valid[i, cols] = True
        if t.velocity_mps is not None:
            velocity[i, cols] = t.velocity_mps
        else:
            velocity[i, cols] = t.speed_mps[:, None] * np.stack(
                [np.cos(t.heading_rad), np.sin(t.heading_rad)], axis=1)
    heading = np.where(valid, _wrap_angle_rad(heading), 0.0)
    velocity += 0.0  # no -0.0 from a zero speed times a negative cosine
    if time_step_s > 0:
        dt_s = time_step_s
    else:
        speed = np.linalg.norm(velocity, axis=-1)
        check_time_step(dt_s, implied_time_step_s(xy, valid, speed), f"{path}: timeStepSize")
    ratio = 1.0
    if sample_rate_hz > 0 and abs(dt_s * sample_rate_hz - 1.0) > 1e-6:
        out_dt = 1.0 / sample_rate_hz
        xy, heading, velocity, valid = resample_tracks(xy, heading, velocity, valid, dt_s,
                                                       out_dt, str(path))
        ratio, dt_s = out_dt / dt_s, out_dt
    return CommonRoadFile(
        path=path, version=version, benchmark_id=root.get("benchmarkID") or "", dt_s=dt_s,
        first_step=first, obstacle_ids=np.array([o.obstacle_id for o in obstacles], np.int64),
        object_types=object_types, xy_m=xy, heading_rad=heading.astype(np.float32),
        velocity_mps=velocity.astype(np.float32), valid=valid, lanes=LaneGraph.build(lanes),
        file_steps_per_step=ratio, library_messages=tuple(messages))


def file_windows(record: CommonRoadFile, config: CommonRoadConfig) -> list[Scenario]:
    """Cut one file's forecasting windows.

    Args:
        record: The file, as read by :func:`read_commonroad_file`.
        config: Window lengths, stride and lane radius.

    Returns:
        Scenarios ordered by focal obstacle id, then start step. Ids are
        ``<file stem>/<obstacle id>/<start step>``.

    Raises:
        EmptyInputError: No obstacle of the file has a focal type.
    """
    focal_types = set(config.focal_types)
    candidates = [i for i, kind in enumerate(record.object_types) if kind in focal_types]
    if not candidates:
        raise EmptyInputError(f"{record.path}: no usable vehicles: {len(record.object_types)} "
                              f"dynamic obstacle(s) of types {sorted(set(record.object_types))}, "
                              f"expected at least one of {sorted(focal_types)}")
    m, w = config.history_steps, config.window_steps
    group = file_group(record.path)
    sample_rate_hz = round(1.0 / record.dt_s, 6)
    out = []
    for focal in candidates:
        for start in window_starts(record.valid[focal], w, config.stride_steps).tolist():
            others = np.flatnonzero(record.valid[:, start:start + m].any(axis=1))
            rows = np.concatenate([[focal], others[others != focal]])
            window = slice(start, start + w)
            obstacle_id = int(record.obstacle_ids[focal])
            start_step = record.first_step + int(round(start * record.file_steps_per_step))
            out.append(Scenario(
                scenario_id=f"{record.path.stem}/{obstacle_id}/{start_step}",
                dataset="commonroad",
                source_file=str(record.path.resolve()),
                source_ids={"file": record.path.name, "obstacle_id": obstacle_id,
                            "start_step": start_step, "group": group,
                            "benchmark_id": record.benchmark_id,
                            "commonroad_version": record.version},
                sample_rate_hz=sample_rate_hz,
                history_steps=m,
                future_steps=config.future_steps,
                track_ids=[str(i) for i in record.obstacle_ids[rows].tolist()],
                object_types=[record.object_types[r] for r in rows.tolist()],
                xy_m=record.xy_m[rows, window],
                heading_rad=record.heading_rad[rows, window],
                velocity_mps=record.velocity_mps[rows, window],
                valid=record.valid[rows, window],
                focal_index=0,
                lanes=record.lanes.crop(record.xy_m[focal, start + m - 1], config.lane_radius_m),
            ))
    return out


def longest_run_steps(record: CommonRoadFile, object_types: Iterable[str]) -> int:
    """Most consecutive valid steps of any obstacle of the given types (0 if none)."""
    wanted = set(object_types)
    rows = [i for i, kind in enumerate(record.object_types) if kind in wanted]
    if not rows:
        return 0
    mask = np.pad(record.valid[rows].astype(np.int8), ((0, 0), (1, 1)))
    edges = np.diff(mask, axis=1)
    _, begin = np.nonzero(edges == 1)
    _, end = np.nonzero(edges == -1)
    # Runs alternate begin/end within each row, and nonzero() walks rows in order.
    return int(np.max(end - begin, initial=0))


# ----------------------------------------------------------------------------- the adapter


@dataclass
class ImportStats:
    """Counts of an import so far (filled while :meth:`CommonRoadAdapter.scenarios` runs).

    Attributes:
        files: Files converted.
        windows: Scenarios yielded.
        obstacles: Dynamic obstacles read.
        focal_vehicles: Distinct (file, obstacle) pairs that are focal in at least one window.
        files_without_windows: Files whose vehicles were all shorter than a window.
        library_warnings: Warnings commonroad-io emitted while reading (logged, not printed).
        library_files: Files that gave at least one of them.
        library_first: The first such message.
    """

    files: int = 0
    windows: int = 0
    obstacles: int = 0
    focal_vehicles: int = 0
    files_without_windows: list[str] = field(default_factory=list)
    library_warnings: int = 0
    library_files: int = 0
    library_first: str = ""


def discover_files(inputs: Sequence[Path]) -> list[Path]:
    """The ``.xml`` files named by ``inputs`` (files, or directories searched non-recursively).

    Returns:
        Files sorted by name (then path), so the order does not depend on how they were named.

    Raises:
        EmptyInputError: No ``.xml`` file was found.
        InputFormatError: An input does not exist.
        DuplicateIdError: Two files share a stem (scenario ids would collide).
    """
    files: list[Path] = []
    for item in inputs:
        if item.is_dir():
            files.extend(p for p in item.glob("*.xml") if p.is_file())
        elif item.is_file():
            files.append(item)
        else:
            raise InputFormatError(f"{item}: no such file or directory, expected CommonRoad "
                                   "XML files or a directory of them")
    if not files:
        raise EmptyInputError(f"{', '.join(map(str, inputs)) or '<no inputs>'}: no .xml files, "
                              "expected CommonRoad XML scenario files")
    files = sorted(set(files), key=lambda p: (p.name, str(p)))
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise DuplicateIdError(f"{p}: file stem {p.stem} repeats {stems[p.stem]}, expected "
                                   "unique stems (they prefix the scenario ids)")
        stems[p.stem] = p
    return files


class CommonRoadAdapter(SourceAdapter):
    """CommonRoad XML files (2018b, 2020a) -> forecasting windows, one split of file groups.

    Attributes:
        cfg: The import settings.
        workers: Processes reading files in parallel (joblib); the output does not depend on it.
        stats: Counts of the import, filled while :meth:`scenarios` runs.
    """

    name = "commonroad"

    def __init__(self, inputs: Sequence[Path], config: CommonRoadConfig | None = None,
                 workers: int = 1) -> None:
        """Find the input files and assign their groups to splits.

        Args:
            inputs: Files and/or directories holding ``.xml`` files.
            config: Settings; the defaults where None.
            workers: Parallel processes, >= 1.

        Raises:
            ConfigError: ``workers`` < 1.
            EmptyInputError: No file, or none in the chosen split.
        """
        if workers < 1:
            raise ConfigError(f"commonroad import: workers={workers}, expected an int >= 1")
        self.cfg = config or CommonRoadConfig()
        self.workers = workers
        self.stats = ImportStats()
        self.all_files = discover_files(inputs)
        self.groups = assign_groups((file_group(p) for p in self.all_files),
                                    self.cfg.val_fraction, self.cfg.split_seed,
                                    self.cfg.test_fraction)
        self._files = [p for p in self.all_files if self.cfg.split is Split.ALL
                       or self.groups[file_group(p)] is self.cfg.split]
        if not self._files:
            raise EmptyInputError(f"{len(self.all_files)} CommonRoad file(s) in "
                                  f"{len(self.groups)} group(s), none in split "
                                  f"{self.cfg.split.value} (val_fraction="
                                  f"{self.cfg.val_fraction}, test_fraction="
                                  f"{self.cfg.test_fraction}), expected at least one")

    def input_files(self) -> list[Path]:
        """The files of the chosen split, sorted by name."""
        return list(self._files)

    def config(self) -> dict[str, Any]:
        """Every setting that changes the output, including the group assignment."""
        cfg = self.cfg
        return {
            "history_steps": cfg.history_steps,
            "future_steps": cfg.future_steps,
            "extra_steps": cfg.extra_steps,
            "stride_steps": cfg.stride_steps,
            "lane_radius_m": cfg.lane_radius_m,
            "focal_types": list(cfg.focal_types),
            "split": cfg.split.value,
            "val_fraction": cfg.val_fraction,
            "split_seed": cfg.split_seed,
            "val_groups": sorted(g for g, s in self.groups.items() if s is Split.VAL),
            "train_groups": sorted(g for g, s in self.groups.items() if s is Split.TRAIN),
            # only with a test split, so sets made before it existed stay up to date
            **({"test_fraction": cfg.test_fraction,
                "test_groups": sorted(g for g, s in self.groups.items() if s is Split.TEST)}
               if cfg.test_fraction > 0 else {}),
            # only where set, so sets made before these options existed stay up to date
            **({"time_step_s": cfg.time_step_s} if cfg.time_step_s > 0 else {}),
            **({"sample_rate_hz": cfg.sample_rate_hz} if cfg.sample_rate_hz != 10.0 else {}),
        }

    def _records(self) -> Iterator[CommonRoadFile]:
        read = functools.partial(read_commonroad_file, time_step_s=self.cfg.time_step_s,
                                 sample_rate_hz=self.cfg.sample_rate_hz)
        if self.workers == 1 or len(self._files) == 1:
            yield from map(read, self._files)
            return
        from joblib import Parallel, delayed

        # Workers only read (the library's parsing is most of the time) and send back the
        # step arrays; windows repeat each agent many times and cost more to pickle than to cut.
        # Results come back in input order, so the shards equal those of a serial run.
        parallel = Parallel(n_jobs=min(self.workers, len(self._files)), return_as="generator")
        yield from parallel(delayed(read)(path) for path in self._files)

    def scenarios(self) -> Iterator[Scenario]:
        """Yield every window of the chosen split, files in name order.

        Raises:
            InputFormatError: Any of its subclasses on the first bad file.
            TrackTooShortError: No file gave a window.
        """
        self.stats = stats = ImportStats()
        longest = 0
        for record in self._records():
            scenarios = file_windows(record, self.cfg)
            stats.files += 1
            stats.obstacles += len(record.object_types)
            stats.windows += len(scenarios)
            stats.focal_vehicles += len({sc.focal_track_id for sc in scenarios})
            if record.library_messages:
                stats.library_warnings += len(record.library_messages)
                stats.library_files += 1
                stats.library_first = stats.library_first or record.library_messages[0]
            longest = max(longest, longest_run_steps(record, self.cfg.focal_types))
            if not scenarios:
                stats.files_without_windows.append(record.path.name)
            yield from scenarios
        if stats.windows == 0:
            raise TrackTooShortError(f"{stats.files} CommonRoad file(s) gave no window: the "
                                     f"longest vehicle track has {longest} consecutive steps, "
                                     f"expected at least {self.cfg.window_steps} (history "
                                     f"{self.cfg.history_steps} + future {self.cfg.future_steps}"
                                     f" + extra {self.cfg.extra_steps})")
        if stats.files_without_windows:
            logger.info("commonroad: %d of %d file(s) gave no window (tracks shorter than %d "
                        "steps)", len(stats.files_without_windows), stats.files,
                        self.cfg.window_steps)
