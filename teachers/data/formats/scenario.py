"""Scenario types: one forecasting problem per :class:`Scenario`, validated when constructed.

A *scenario* is one forecasting problem: every agent's track over ``num_steps`` timesteps at
``sample_rate_hz``, which agent is focal, and the lane map near the focal agent. The first
``history_steps`` (M) steps are observed, the next ``future_steps`` (T) are to be predicted; a
scenario may hold extra steps after M + T so that windows shifted by s frames (history frames
1+s..M+s) still have ground truth. Values of invalid steps are 0 and must be ignored.

This module holds the types, their vocabularies (:data:`DATASETS`, :data:`OBJECT_TYPES`) and
their validation (the physical bounds, :func:`check_coordinates_m`); their Arrow schema and
encoding, the form scenario shards take on disk, is :mod:`teachers.data.formats.scenario_arrow`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teachers.data.formats.paths import not_utf8
from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    InvalidValueError,
    SchemaError,
    TrackTooShortError,
)

#: The object-type vocabulary every adapter maps its source's types onto.
OBJECT_TYPES: tuple[str, ...] = (
    "vehicle",
    "bus",
    "truck",
    "motorcyclist",
    "cyclist",
    "pedestrian",
    "static",
    "unknown",
)
OBJECT_TYPE_INDEX: dict[str, int] = {name: i for i, name in enumerate(OBJECT_TYPES)}
DATASETS: tuple[str, ...] = ("av2", "av1", "commonroad", "sumo", "womd")


#: Bounds of physically possible values; anything beyond is a unit or encoding error. 1e7 m
#: holds every UTM northing and local frame; 150 m/s (540 km/h) is faster than any road user;
#: headings are radians, unwrapped by at most a few turns.
MAX_ABS_COORDINATE_M = 1.0e7
MAX_SPEED_MPS = 150.0
MAX_ABS_HEADING_RAD = 8.0 * np.pi
#: Largest box length or width, metres: longer than any road user (a road train is about 55 m),
#: so a larger one is a unit error (millimetres given?).
MAX_BOX_SIZE_M = 100.0


@dataclass(frozen=True, eq=False)
class LaneMap:
    """Lane segments of one scenario, ``L`` lanes.

    Attributes:
        lane_ids: ``[L]`` int64, unique.
        source_lane_ids: ``L`` strings, the source's own lane ids.
        centerlines_m: ``L`` arrays of shape ``[P_l, 2]`` float64, metres, ``P_l >= 2``.
        successors: ``L`` int64 arrays of lane ids.
        predecessors: ``L`` int64 arrays of lane ids.
        left_neighbor: ``[L]`` int64 lane id, -1 where there is none.
        right_neighbor: ``[L]`` int64 lane id, -1 where there is none.
        is_intersection: ``[L]`` bool.
    """

    lane_ids: np.ndarray
    source_lane_ids: list[str]
    centerlines_m: list[np.ndarray]
    successors: list[np.ndarray]
    predecessors: list[np.ndarray]
    left_neighbor: np.ndarray
    right_neighbor: np.ndarray
    is_intersection: np.ndarray

    @staticmethod
    def empty() -> LaneMap:
        """A map with no lanes (for sources without a map)."""
        return LaneMap(
            lane_ids=np.zeros(0, np.int64),
            source_lane_ids=[],
            centerlines_m=[],
            successors=[],
            predecessors=[],
            left_neighbor=np.zeros(0, np.int64),
            right_neighbor=np.zeros(0, np.int64),
            is_intersection=np.zeros(0, bool),
        )

    @property
    def num_lanes(self) -> int:
        """Number of lanes L."""
        return int(self.lane_ids.shape[0])

    def validate(self, where: str) -> None:
        """Check shapes, finiteness, unique ids and that every reference resolves.

        Args:
            where: Text naming the file and scenario, used in error messages.

        Raises:
            DuplicateIdError: Two lanes share an id.
            DanglingReferenceError: A successor, predecessor or neighbour is not a lane here.
            InvalidValueError: A centerline is too short or not finite.
        """
        n = self.num_lanes
        for name in ("source_lane_ids", "centerlines_m", "successors", "predecessors"):
            if len(getattr(self, name)) != n:
                raise SchemaError(f"{where}: lane map field {name} has {len(getattr(self, name))} "
                                  f"entries, expected {n} (one per lane)")
        for name in ("left_neighbor", "right_neighbor", "is_intersection"):
            if getattr(self, name).shape != (n,):
                raise SchemaError(f"{where}: lane map field {name} has shape "
                                  f"{getattr(self, name).shape}, expected ({n},)")
        ids, counts = np.unique(self.lane_ids, return_counts=True)
        if np.any(counts > 1):
            raise DuplicateIdError(f"{where}: lane id {int(ids[counts > 1][0])} occurs "
                                   f"{int(counts.max())} times, expected unique lane ids")
        lane_ids = self.lane_ids.tolist()
        for i, line in enumerate(self.centerlines_m):
            if line.ndim != 2 or line.shape[1] != 2 or line.shape[0] < 2:
                raise InvalidValueError(f"{where}: lane {lane_ids[i]} centerline has shape "
                                        f"{line.shape}, expected [P >= 2, 2]")
        if n:
            # One pass over every vertex; the loop below runs only to name a failing lane.
            points = np.concatenate(self.centerlines_m)
            if not np.all(np.isfinite(points)) or \
                    not np.abs(points).max() <= MAX_ABS_COORDINATE_M:
                for i, line in enumerate(self.centerlines_m):
                    if not np.all(np.isfinite(line)):
                        raise InvalidValueError(f"{where}: lane {lane_ids[i]} centerline holds "
                                                "NaN or inf")
                    check_coordinates_m(line, f"{where}: lane {lane_ids[i]} centerline")
        known = set(lane_ids)
        if n and known.issuperset(np.concatenate(
                [*self.successors, *self.predecessors, self.left_neighbor[self.left_neighbor >= 0],
                 self.right_neighbor[self.right_neighbor >= 0]]).tolist()):
            return  # every reference resolves; the loop below names the first that does not
        for i, lane_id in enumerate(lane_ids):
            refs = [*self.successors[i].tolist(), *self.predecessors[i].tolist()]
            refs += [r for r in (int(self.left_neighbor[i]), int(self.right_neighbor[i])) if r >= 0]
            for ref in refs:
                if ref not in known:
                    raise DanglingReferenceError(f"{where}: lane {lane_id} refers to lane {ref}, "
                                                 "which is not in the map")


@dataclass(frozen=True, eq=False)
class Scenario:
    """One forecasting scenario: ``A`` agents over ``W`` steps plus a lane map.

    Attributes:
        scenario_id: Unique id within a shard set.
        dataset: One of :data:`DATASETS`.
        source_file: Input file the scenario came from.
        source_ids: Original ids (scenario, city, window start, ...), JSON-serialisable.
        sample_rate_hz: Sampling rate, Hz (finite and > 0, checked by :meth:`validate`).
        history_steps: M, observed steps.
        future_steps: T, steps to predict.
        track_ids: ``A`` original track ids, unique.
        object_types: ``A`` entries of :data:`OBJECT_TYPES`.
        xy_m: ``[A, W, 2]`` float64 positions, metres, source frame.
        heading_rad: ``[A, W]`` float32, counter-clockwise from +x.
        velocity_mps: ``[A, W, 2]`` float32, source frame.
        valid: ``[A, W]`` bool observation mask.
        focal_index: Index of the focal agent in the track arrays.
        lanes: The lane map near the focal agent.
        length_m: ``[A, W]`` float32 box length (along the heading), metres, or None for a
            source without boxes; given with ``width_m`` or not at all. WOMD records a box
            per state, so the size may change from step to step.
        width_m: ``[A, W]`` float32 box width (across the heading), metres, or None.
    """

    scenario_id: str
    dataset: str
    source_file: str
    source_ids: dict[str, Any]
    sample_rate_hz: float
    history_steps: int
    future_steps: int
    track_ids: list[str]
    object_types: list[str]
    xy_m: np.ndarray
    heading_rad: np.ndarray
    velocity_mps: np.ndarray
    valid: np.ndarray
    focal_index: int
    lanes: LaneMap = field(default_factory=LaneMap.empty)
    length_m: np.ndarray | None = None
    width_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_agents(self) -> int:
        """Number of agents A."""
        return len(self.track_ids)

    @property
    def num_steps(self) -> int:
        """Number of timesteps W."""
        return int(self.valid.shape[1])

    @property
    def has_boxes(self) -> bool:
        """Whether the scenario holds box sizes (``length_m`` and ``width_m``)."""
        return self.length_m is not None

    @property
    def focal_track_id(self) -> str:
        """Original id of the focal agent."""
        return self.track_ids[self.focal_index]

    def validate(self) -> None:
        """Check every invariant of the type; raise a named error naming file and ids."""
        # ids read from Arrow, CSV or XML are text already; a file name need not be
        for label, text in (("source file", self.source_file), ("scenario id", self.scenario_id)):
            if (err := not_utf8(str(text))) is not None:
                # a file name of bytes that are not UTF-8 (decoded with surrogates): the shards
                # store text as UTF-8, so say which name to change instead of failing later
                raise InvalidValueError(f"{ascii(self.source_file)}: the {label} "
                                        f"{ascii(text)} is not valid UTF-8 text ({err.reason}); "
                                        "rename the file (shards store names as UTF-8)") from err
        where = f"{self.source_file}: scenario {self.scenario_id}"
        a = len(self.track_ids)
        if self.dataset not in DATASETS:
            raise SchemaError(f"{where}: dataset {self.dataset!r}, expected one of {DATASETS}")
        if self.valid.ndim != 2 or self.valid.shape[0] != a or self.valid.dtype != np.bool_:
            raise SchemaError(f"{where}: valid has shape {self.valid.shape} dtype "
                              f"{self.valid.dtype}, expected [{a}, W] bool")
        s = self.valid.shape[1]
        expected = {"xy_m": (a, s, 2), "heading_rad": (a, s), "velocity_mps": (a, s, 2)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise SchemaError(f"{where}: {name} has shape {getattr(self, name).shape}, "
                                  f"expected {shape}")
        if len(self.object_types) != a:
            raise SchemaError(f"{where}: {len(self.object_types)} object types for {a} tracks")
        rate = self.sample_rate_hz
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.floating)) or \
                not (math.isfinite(rate) and rate > 0):
            # velocities, seconds and horizons divide by the step duration 1 / rate
            raise InvalidValueError(f"{where}: sample_rate_hz={rate!r}, expected a finite "
                                    "rate > 0 (steps per second)")
        if self.history_steps < 1 or self.future_steps < 1:
            raise InvalidValueError(f"{where}: history_steps={self.history_steps}, "
                                    f"future_steps={self.future_steps}, expected both >= 1")
        if s < self.history_steps + self.future_steps:
            raise TrackTooShortError(f"{where}: {s} steps, expected at least M + T = "
                                     f"{self.history_steps + self.future_steps}")
        if len(set(self.track_ids)) != a:
            dup = next(t for t in self.track_ids if self.track_ids.count(t) > 1)
            raise DuplicateIdError(f"{where}: track id {dup} occurs twice, expected unique ids")
        bad_types = set(self.object_types) - set(OBJECT_TYPES)
        if bad_types:
            raise SchemaError(f"{where}: object types {sorted(bad_types)} not in {OBJECT_TYPES}")
        if not 0 <= self.focal_index < a:
            raise SchemaError(f"{where}: focal index {self.focal_index} outside [0, {a})")
        for name in ("xy_m", "heading_rad", "velocity_mps"):
            values = getattr(self, name)
            finite = np.isfinite(values)
            if finite.all():
                continue
            bad = ~finite & (self.valid[..., None] if values.ndim == 3 else self.valid)
            if np.any(bad):
                track = int(np.argwhere(bad)[0][0])
                raise InvalidValueError(f"{where}: track {self.track_ids[track]} has NaN or inf "
                                        f"in {name} at a valid step")
        self._check_physical_bounds(where)
        self._check_boxes(where)
        if not self.valid[self.focal_index, self.history_steps - 1]:
            raise TrackTooShortError(f"{where}: focal track {self.focal_track_id} is not observed "
                                     f"at the last history step {self.history_steps - 1}")
        self.lanes.validate(where)


    def _check_boxes(self, where: str) -> None:
        """Box sizes: both or neither, ``[A, W]`` floats, finite and in [0, 100] m where valid."""
        if (self.length_m is None) != (self.width_m is None):
            given, missing = (("length_m", "width_m") if self.width_m is None
                              else ("width_m", "length_m"))
            raise SchemaError(f"{where}: {given} is given without {missing}, expected both box "
                              "sizes or neither")
        if self.length_m is None or self.width_m is None:
            return
        for name in ("length_m", "width_m"):
            values = getattr(self, name)
            if not isinstance(values, np.ndarray) or values.shape != self.valid.shape \
                    or values.dtype.kind != "f":
                shape = getattr(values, "shape", None)
                dtype = getattr(values, "dtype", type(values).__name__)
                raise SchemaError(f"{where}: {name} has shape {shape} dtype {dtype}, expected "
                                  f"{list(self.valid.shape)} float (one size per track and step)")
            with np.errstate(invalid="ignore"):
                bad = ~((values >= 0) & (values <= MAX_BOX_SIZE_M)) & self.valid
            if np.any(bad):
                track, step = (int(v) for v in np.argwhere(bad)[0])
                raise InvalidValueError(
                    f"{where}: track {self.track_ids[track]} has {name} "
                    f"{float(values[track, step]):.6g} at step {step}, expected finite metres in "
                    f"[0, {MAX_BOX_SIZE_M:g}] (a box size; millimetres given?)")

    def _check_physical_bounds(self, where: str) -> None:
        """Positions, speeds and headings a real road user can have (see the bounds above)."""
        valid = self.valid
        speed = np.hypot(self.velocity_mps[..., 0], self.velocity_mps[..., 1])
        checks = (
            # the larger |x|, |y| per step (max over an axis of 2 is slower in numpy)
            ("xy_m", np.maximum(np.abs(self.xy_m[..., 0]), np.abs(self.xy_m[..., 1])),
             MAX_ABS_COORDINATE_M, "m", "metres in a local or projected frame"),
            ("velocity_mps", speed, MAX_SPEED_MPS, "m/s", "a road user's speed"),
            ("heading_rad", np.abs(self.heading_rad), MAX_ABS_HEADING_RAD, "rad",
             "radians (degrees given?)"),
        )
        for name, magnitude, bound, unit, meaning in checks:
            bad = (magnitude > bound) & valid
            if np.any(bad):
                track, step = (int(v) for v in np.argwhere(bad)[0])
                raise InvalidValueError(
                    f"{where}: track {self.track_ids[track]} has {name} of magnitude "
                    f"{float(magnitude[track, step]):.6g} {unit} at step {step}, expected at most "
                    f"{bound:g} {unit} ({meaning})")


def check_coordinates_m(points_m: np.ndarray, what: str) -> None:
    """Raise :class:`InvalidValueError` unless every coordinate is within the physical bound.

    Args:
        points_m: ``[..., 2]`` coordinates, metres (finite).
        what: Names the file and object in the message.
    """
    if points_m.size and float(np.abs(points_m).max()) > MAX_ABS_COORDINATE_M:
        raise InvalidValueError(f"{what} has a coordinate of magnitude "
                                f"{float(np.abs(points_m).max()):.6g} m, expected at most "
                                f"{MAX_ABS_COORDINATE_M:g} m (metres in a local or projected "
                                "frame)")


#: ``source_ids`` key set to False on a scenario without its future (a test split: AV2,
#: WOMD); a scenario without the key has one.
HAS_FUTURE_KEY = "has_future"


def has_future(scenario: Scenario) -> bool:
    """Whether ``scenario`` has a ground-truth future (False for the AV2 and WOMD test splits)."""
    return scenario.source_ids.get(HAS_FUTURE_KEY, True) is not False
