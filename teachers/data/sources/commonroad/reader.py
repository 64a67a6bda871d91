"""Reading CommonRoad XML (format 2018b and 2020a) into step-aligned tracks and a lane graph.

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

What the library warns while reading is collected per file (:attr:`CommonRoadFile.library_messages`,
logged at DEBUG level) instead of printed. The stated ``timeStepSize`` is checked against the
recorded motion (:mod:`teachers.data.sources.timing`) and the tracks are resampled to the shard
rate.

Per file, ``L`` lanelets become a :class:`~teachers.data.view.lanes.LaneGraph` (centerline = mean of
left and right bound; successors, predecessors; a left/right neighbour only where it drives in
the same direction; ``is_intersection`` from the 2020a lanelet type ``intersection`` or an
``intersection`` element; in files with neither, such as every 2018b file, derived from the
geometry by :func:`~teachers.data.view.lanes.junction_lanes`: forks, merges and crossing
centerlines); a reference that does not resolve within the file is a
:class:`DanglingReferenceError`. Dynamic obstacles become tracks over the file's steps:
position, orientation as heading, ``velocity`` (a speed in the state types recorded data uses)
times the heading's unit vector as ``vx, vy``; static obstacles carry no track and are skipped.
"""

from __future__ import annotations

import contextlib
import logging
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from teachers.data.formats.scenario import MAX_ABS_HEADING_RAD, LaneMap, check_coordinates_m
from teachers.data.geometry import resample_polyline, velocity_from_speed, wrap_angle_rad
from teachers.data.sources.pivot import pivot_rows
from teachers.data.sources.timing import check_time_step, implied_time_step_s, resample_tracks
from teachers.data.view.lanes import LaneGraph, junction_lanes
from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingElementError,
    UnsupportedVersionError,
)

logger = logging.getLogger(__name__)

#: CommonRoad XML versions this module reads (through commonroad-io).
SUPPORTED_VERSIONS: tuple[str, ...] = ("2018b", "2020a")

#: CommonRoad obstacle type -> :data:`teachers.data.formats.scenario.OBJECT_TYPES`.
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

_OBSTACLE_TAGS = {"2018b": ("obstacle",),
                  "2020a": ("dynamicObstacle", "staticObstacle", "environmentObstacle",
                            "phantomObstacle")}
_STATE_TAGS_REQUIRED = ("time", "position", "orientation", "velocity")
#: Largest obstacles x time steps grid a file may make (50 M cells, about 2 GB of arrays):
#: checked before anything is allocated, so a stray ``<time>`` cannot exhaust memory.
MAX_GRID_CELLS = 50_000_000


@dataclass(frozen=True, eq=False)
class CommonRoadFile:
    """The tracks and lanes of one CommonRoad file: ``A`` dynamic obstacles over ``W`` steps.

    Step ``k`` of the arrays is the file's time step ``first_step + k``.

    Attributes:
        path: The file, as given.
        version: Its ``commonRoadVersion``.
        benchmark_id: Its ``benchmarkID`` attribute ("" where absent).
        dt_s: Its ``timeStepSize``, seconds.
        first_step: Time step of array index 0.
        obstacle_ids: ``[A]`` int64, ascending.
        object_types: ``A`` entries of :data:`OBJECT_TYPES`.
        xy_m: ``[A, W, 2]`` float64 positions, metres, 0 where invalid.
        heading_rad: ``[A, W]`` float32 in [-pi, pi), 0 where invalid.
        velocity_mps: ``[A, W, 2]`` float32, 0 where invalid.
        valid: ``[A, W]`` bool.
        lanes: Every lanelet of the file, in lanelet id order.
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
            trajectory = obstacle.find("trajectory")
            for state in [initial, *(trajectory.findall("state") if trajectory is not None
                                     else [])]:
                _check_orientation(state, path, obstacle_id)


def _check_orientation(state: ElementTree.Element, path: Path, obstacle_id: int) -> None:
    """Refuse an orientation beyond +-MAX_ABS_HEADING_RAD before commonroad-io reads it.

    commonroad-io brings an orientation into [-2 pi, 2 pi] by subtracting 2 pi in a loop, so
    ``inf`` never ends and ``1e12`` runs for hours; the message is the one :func:`_track`
    gives such a heading. Text that is not a number is left to :func:`_diagnose`.
    """
    orientation = state.find("orientation")
    if orientation is None:
        return
    exact = orientation.find("exact")
    texts = [exact.text] if exact is not None else [orientation.findtext("intervalStart"),
                                                    orientation.findtext("intervalEnd")]
    for text in texts:
        try:
            value = float(text or "")
        except ValueError:
            continue
        if abs(value) > MAX_ABS_HEADING_RAD:  # inf too; NaN is refused after the parse
            step = (state.findtext("time/exact") or "?").strip()
            raise InvalidValueError(f"{path}: obstacle {obstacle_id} at time step {step}: "
                                    f"orientation {value:g} rad, expected radians within "
                                    f"+-{MAX_ABS_HEADING_RAD:.4g} (heading_rad; degrees "
                                    "given?)")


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
            recorded motion by :func:`teachers.data.sources.timing.check_time_step`).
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
    if num_steps * len(tracks) > MAX_GRID_CELLS:
        last = max(tracks, key=lambda t: int(t.steps[-1]))
        late = obstacles[tracks.index(last)].obstacle_id
        raise InvalidValueError(
            f"{path}: time steps {first} .. {int(last.steps[-1])} (obstacle {late}) over "
            f"{len(tracks)} obstacles make a {len(tracks)} x {num_steps} grid, expected at most "
            f"{MAX_GRID_CELLS:,} cells (a recording of hours at most; is a <time> wrong?)")
    rows = {
        "xy": (np.concatenate([t.xy_m for t in tracks]), np.float64),
        "heading": (np.concatenate([t.heading_rad for t in tracks]), np.float64),
        "velocity": (np.concatenate([velocity_from_speed(t.speed_mps, t.heading_rad)
                                     if t.velocity_mps is None else t.velocity_mps
                                     for t in tracks]), np.float64),
    }
    # _track already refused two states at one time step, naming the obstacle.
    valid, pivoted = pivot_rows(
        np.repeat(np.arange(len(tracks), dtype=np.int64), [len(t.steps) for t in tracks]),
        np.concatenate([t.steps for t in tracks]) - first,
        [str(o.obstacle_id) for o in obstacles], num_steps, rows, str(path), "time step")
    xy, heading, velocity = pivoted["xy"], pivoted["heading"], pivoted["velocity"]
    heading = np.where(valid, wrap_angle_rad(heading), 0.0)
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
        velocity_mps=velocity.astype(np.float32), valid=valid,
        lanes=LaneGraph.from_lane_map(lanes, str(path)),
        file_steps_per_step=ratio, library_messages=tuple(messages))
