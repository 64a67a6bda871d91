"""Scenario types and the versioned Arrow schema of scenario shards.

A *scenario* is one forecasting problem: every agent's track over ``num_steps`` timesteps at
``sample_rate_hz``, which agent is focal, and the lane map near the focal agent. The first
``history_steps`` (M) steps are observed, the next ``future_steps`` (T) are to be predicted; a
scenario may hold extra steps after M + T so that windows shifted by s frames (history frames
1+s..M+s) still have ground truth.

Shard schema, version 1 (one Parquet row per scenario; readable by polars and duckdb)::

    scenario_id      string        unique within a shard set
    dataset          string        "av2" | "av1" | "commonroad" | "sumo" | "womd"
    source_file      string        input file the scenario came from (absolute path)
    source_ids       string        JSON object of original ids (scenario, city, map, window start)
    sample_rate_hz   float32       10.0 for every current source
    history_steps    int32         M (20 for Argoverse 1 style, 50 for Argoverse 2)
    future_steps     int32         T (30 / 60)
    num_steps        int32         W >= M + T, length of every per-step list below
    focal_track_id   string        track_id of the agent to forecast
    tracks           list<struct>  one per agent:
        track_id     string        original track id (unique within the scenario)
        object_type  string        one of OBJECT_TYPES
        x, y         list<float64> metres, world/map frame of the source, W entries
        heading      list<float32> radians, counter-clockwise from the +x axis, W entries
        vx, vy       list<float32> metres per second, world frame, W entries
        valid        list<bool>    whether the agent was observed at that step, W entries
    lanes            list<struct>  lane segments near the focal agent:
        lane_id          int64          unique within the scenario
        source_lane_id   string         the source's own id (SUMO lane names, lanelet ids)
        centerline_x/_y  list<float64>  metres, same frame as tracks, >= 2 points, in travel order
        successors       list<int64>    lane_ids in this scenario
        predecessors     list<int64>    lane_ids in this scenario
        left_neighbor    int64 (null)   lane_id or null
        right_neighbor   int64 (null)   lane_id or null
        is_intersection  bool

Values of invalid steps are 0 and must be ignored. The schema version is stored in the Parquet
key-value metadata under ``teachers.schema_version`` and in the shard set's manifest.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    InvalidValueError,
    SchemaError,
    SchemaVersionError,
    TrackTooShortError,
)

SCHEMA_VERSION = 1
SCHEMA_VERSION_KEY = b"teachers.schema_version"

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

_TRACK_TYPE = pa.struct(
    [
        ("track_id", pa.string()),
        ("object_type", pa.string()),
        ("x", pa.list_(pa.float64())),
        ("y", pa.list_(pa.float64())),
        ("heading", pa.list_(pa.float32())),
        ("vx", pa.list_(pa.float32())),
        ("vy", pa.list_(pa.float32())),
        ("valid", pa.list_(pa.bool_())),
    ]
)
_LANE_TYPE = pa.struct(
    [
        ("lane_id", pa.int64()),
        ("source_lane_id", pa.string()),
        ("centerline_x", pa.list_(pa.float64())),
        ("centerline_y", pa.list_(pa.float64())),
        ("successors", pa.list_(pa.int64())),
        ("predecessors", pa.list_(pa.int64())),
        ("left_neighbor", pa.int64()),
        ("right_neighbor", pa.int64()),
        ("is_intersection", pa.bool_()),
    ]
)
SCENARIO_SCHEMA = pa.schema(
    [
        ("scenario_id", pa.string()),
        ("dataset", pa.string()),
        ("source_file", pa.string()),
        ("source_ids", pa.string()),
        ("sample_rate_hz", pa.float32()),
        ("history_steps", pa.int32()),
        ("future_steps", pa.int32()),
        ("num_steps", pa.int32()),
        ("focal_track_id", pa.string()),
        ("tracks", pa.list_(_TRACK_TYPE)),
        ("lanes", pa.list_(_LANE_TYPE)),
    ],
    metadata={SCHEMA_VERSION_KEY: str(SCHEMA_VERSION).encode()},
)


#: Bounds of physically possible values; anything beyond is a unit or encoding error. 1e7 m
#: holds every UTM northing and local frame; 150 m/s (540 km/h) is faster than any road user;
#: headings are radians, unwrapped by at most a few turns.
MAX_ABS_COORDINATE_M = 1.0e7
MAX_SPEED_MPS = 150.0
MAX_ABS_HEADING_RAD = 8.0 * np.pi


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
        sample_rate_hz: Sampling rate, Hz.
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
    def focal_track_id(self) -> str:
        """Original id of the focal agent."""
        return self.track_ids[self.focal_index]

    def validate(self) -> None:
        """Check every invariant of the type; raise a named error naming file and ids."""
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
            mask = self.valid[..., None] if values.ndim == 3 else self.valid
            bad = ~np.isfinite(values) & mask
            if np.any(bad):
                track = int(np.argwhere(bad)[0][0])
                raise InvalidValueError(f"{where}: track {self.track_ids[track]} has NaN or inf "
                                        f"in {name} at a valid step")
        self._check_physical_bounds(where)
        if not self.valid[self.focal_index, self.history_steps - 1]:
            raise TrackTooShortError(f"{where}: focal track {self.focal_track_id} is not observed "
                                     f"at the last history step {self.history_steps - 1}")
        self.lanes.validate(where)


    def _check_physical_bounds(self, where: str) -> None:
        """Positions, speeds and headings a real road user can have (see the bounds above)."""
        valid = self.valid
        speed = np.hypot(self.velocity_mps[..., 0], self.velocity_mps[..., 1])
        checks = (
            ("xy_m", np.abs(self.xy_m).max(axis=-1), MAX_ABS_COORDINATE_M, "m",
             "metres in a local or projected frame"),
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


# ----------------------------------------------------------------------------- Arrow encoding


def _offsets_of(lengths: np.ndarray) -> pa.Array:
    offsets = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return pa.array(offsets)


def _list_array(flat: np.ndarray, lengths: np.ndarray, value_type: pa.DataType) -> pa.ListArray:
    return pa.ListArray.from_arrays(_offsets_of(lengths), pa.array(flat, type=value_type))


def _concat(parts: list[np.ndarray], dtype: Any) -> np.ndarray:
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


def scenarios_to_table(scenarios: list[Scenario]) -> pa.Table:
    """Encode scenarios as an Arrow table of :data:`SCENARIO_SCHEMA` (vectorised).

    Args:
        scenarios: Validated scenarios.

    Returns:
        A table with one row per scenario.
    """
    n_tracks = np.array([sc.num_agents for sc in scenarios], np.int64)
    step_len = np.concatenate(
        [np.full(sc.num_agents, sc.num_steps, np.int64) for sc in scenarios]
    ) if scenarios else np.zeros(0, np.int64)

    def per_step(get: Any, dtype: Any, value_type: pa.DataType) -> pa.ListArray:
        flat = _concat([np.asarray(get(sc), dtype).reshape(-1) for sc in scenarios], dtype)
        return _list_array(flat, step_len, value_type)

    track_struct = pa.StructArray.from_arrays(
        [
            pa.array([t for sc in scenarios for t in sc.track_ids], pa.string()),
            pa.array([t for sc in scenarios for t in sc.object_types], pa.string()),
            per_step(lambda sc: sc.xy_m[..., 0], np.float64, pa.float64()),
            per_step(lambda sc: sc.xy_m[..., 1], np.float64, pa.float64()),
            per_step(lambda sc: sc.heading_rad, np.float32, pa.float32()),
            per_step(lambda sc: sc.velocity_mps[..., 0], np.float32, pa.float32()),
            per_step(lambda sc: sc.velocity_mps[..., 1], np.float32, pa.float32()),
            per_step(lambda sc: sc.valid, np.bool_, pa.bool_()),
        ],
        fields=list(_TRACK_TYPE),
    )
    tracks = pa.ListArray.from_arrays(_offsets_of(n_tracks), track_struct)

    lane_maps = [sc.lanes for sc in scenarios]
    n_lanes = np.array([lm.num_lanes for lm in lane_maps], np.int64)
    lines = [line for lm in lane_maps for line in lm.centerlines_m]
    line_len = np.array([len(line) for line in lines], np.int64)
    succ = [s for lm in lane_maps for s in lm.successors]
    pred = [p for lm in lane_maps for p in lm.predecessors]

    def neighbor(name: str) -> pa.Array:
        values = _concat([getattr(lm, name) for lm in lane_maps], np.int64)
        return pa.array(values, pa.int64(), mask=values < 0)

    lane_struct = pa.StructArray.from_arrays(
        [
            pa.array(_concat([lm.lane_ids for lm in lane_maps], np.int64), pa.int64()),
            pa.array([s for lm in lane_maps for s in lm.source_lane_ids], pa.string()),
            _list_array(_concat([ln[:, 0] for ln in lines], np.float64), line_len, pa.float64()),
            _list_array(_concat([ln[:, 1] for ln in lines], np.float64), line_len, pa.float64()),
            _list_array(_concat(succ, np.int64), np.array([len(s) for s in succ], np.int64),
                        pa.int64()),
            _list_array(_concat(pred, np.int64), np.array([len(p) for p in pred], np.int64),
                        pa.int64()),
            neighbor("left_neighbor"),
            neighbor("right_neighbor"),
            pa.array(_concat([lm.is_intersection for lm in lane_maps], np.bool_), pa.bool_()),
        ],
        fields=list(_LANE_TYPE),
    )
    lanes = pa.ListArray.from_arrays(_offsets_of(n_lanes), lane_struct)
    columns = [
        pa.array([sc.scenario_id for sc in scenarios], pa.string()),
        pa.array([sc.dataset for sc in scenarios], pa.string()),
        pa.array([sc.source_file for sc in scenarios], pa.string()),
        pa.array([json.dumps(sc.source_ids, sort_keys=True) for sc in scenarios], pa.string()),
        pa.array([sc.sample_rate_hz for sc in scenarios], pa.float32()),
        pa.array([sc.history_steps for sc in scenarios], pa.int32()),
        pa.array([sc.future_steps for sc in scenarios], pa.int32()),
        pa.array([sc.num_steps for sc in scenarios], pa.int32()),
        pa.array([sc.focal_track_id for sc in scenarios], pa.string()),
        tracks,
        lanes,
    ]
    return pa.Table.from_arrays(columns, schema=SCENARIO_SCHEMA)


def check_schema(schema: pa.Schema, where: str) -> None:
    """Raise unless ``schema`` is the scenario schema of this package's version.

    Args:
        schema: Schema read from a shard.
        where: The shard's path, for messages.

    Raises:
        SchemaVersionError: The shard declares another schema version.
        SchemaError: A field is missing or has another type.
    """
    meta = schema.metadata or {}
    version = meta.get(SCHEMA_VERSION_KEY)
    if version is None:
        raise SchemaVersionError(f"{where}: no {SCHEMA_VERSION_KEY.decode()} metadata; "
                                 "not a teachers scenario shard")
    if version != str(SCHEMA_VERSION).encode():
        raise SchemaVersionError(f"{where}: schema version {version.decode()}, this package "
                                 f"reads version {SCHEMA_VERSION}")
    for expected in SCENARIO_SCHEMA:
        if expected.name not in schema.names:
            raise SchemaError(f"{where}: missing column {expected.name!r}")
        actual = schema.field(expected.name).type
        if actual != expected.type:
            raise SchemaError(f"{where}: column {expected.name!r} has type {actual}, "
                              f"expected {expected.type}")


def _offsets(arr: pa.Array) -> np.ndarray:
    return np.asarray(arr.offsets, np.int64)


def _values(arr: pa.ListArray) -> pa.Array:
    # .values ignores a slice offset; flatten() respects it but copies: use offsets explicitly.
    return arr.values


def table_to_scenarios(table: pa.Table, where: str = "<table>") -> list[Scenario]:
    """Decode a :data:`SCENARIO_SCHEMA` table into validated scenarios.

    Args:
        table: A table read from a shard.
        where: The shard's path, for messages.

    Returns:
        One :class:`Scenario` per row, in row order.
    """
    check_schema(table.schema, where)
    table = table.combine_chunks()
    if table.num_rows == 0:
        return []
    col = {name: table.column(name).chunk(0) for name in table.column_names}
    tracks: pa.ListArray = col["tracks"]
    t_off = _offsets(tracks)
    t_struct = _values(tracks)
    fields = dict(zip([f.name for f in _TRACK_TYPE], t_struct.flatten(), strict=True))
    step_off = _offsets(fields["x"])
    step = {name: np.asarray(_values(fields[name]).to_numpy(zero_copy_only=False))
            for name in ("x", "y", "heading", "vx", "vy", "valid")}
    track_ids = fields["track_id"].to_pylist()
    object_types = fields["object_type"].to_pylist()

    lanes: pa.ListArray = col["lanes"]
    l_off = _offsets(lanes)
    l_struct = _values(lanes)
    lf = dict(zip([f.name for f in _LANE_TYPE], l_struct.flatten(), strict=True))
    line_off = _offsets(lf["centerline_x"])
    cx = np.asarray(_values(lf["centerline_x"]).to_numpy(zero_copy_only=False))
    cy = np.asarray(_values(lf["centerline_y"]).to_numpy(zero_copy_only=False))
    succ_off, pred_off = _offsets(lf["successors"]), _offsets(lf["predecessors"])
    succ_v = np.asarray(_values(lf["successors"]).to_numpy(zero_copy_only=False), np.int64)
    pred_v = np.asarray(_values(lf["predecessors"]).to_numpy(zero_copy_only=False), np.int64)
    lane_ids = np.asarray(lf["lane_id"].to_numpy(zero_copy_only=False), np.int64)
    src_lane = lf["source_lane_id"].to_pylist()
    left = np.asarray(lf["left_neighbor"].fill_null(-1).to_numpy(zero_copy_only=False), np.int64)
    right = np.asarray(lf["right_neighbor"].fill_null(-1).to_numpy(zero_copy_only=False),
                       np.int64)
    inter = np.asarray(lf["is_intersection"].to_numpy(zero_copy_only=False), np.bool_)

    rows = {name: col[name].to_pylist() for name in (
        "scenario_id", "dataset", "source_file", "source_ids", "sample_rate_hz",
        "history_steps", "future_steps", "num_steps", "focal_track_id")}
    out = []
    for r in range(table.num_rows):
        a0, a1 = int(t_off[r]), int(t_off[r + 1])
        s = int(rows["num_steps"][r])
        lo, hi = int(step_off[a0]), int(step_off[a1])
        if hi - lo != (a1 - a0) * s:
            raise SchemaError(f"{where}: scenario {rows['scenario_id'][r]} has per-step lists "
                              f"of total length {hi - lo}, expected {(a1 - a0) * s}")

        def grab(name: str, dtype: Any, lo: int = lo, hi: int = hi, n: int = a1 - a0,
                 s: int = s) -> np.ndarray:
            return step[name][lo:hi].astype(dtype, copy=False).reshape(n, s)

        ids = track_ids[a0:a1]
        focal = rows["focal_track_id"][r]
        if focal not in ids:
            raise DanglingReferenceError(f"{where}: scenario {rows['scenario_id'][r]} focal "
                                         f"track {focal} is not among its tracks")
        b0, b1 = int(l_off[r]), int(l_off[r + 1])
        lanes_map = LaneMap(
            lane_ids=lane_ids[b0:b1].copy(),
            source_lane_ids=src_lane[b0:b1],
            centerlines_m=[np.stack([cx[line_off[i]:line_off[i + 1]],
                                     cy[line_off[i]:line_off[i + 1]]], axis=1)
                           for i in range(b0, b1)],
            successors=[succ_v[succ_off[i]:succ_off[i + 1]] for i in range(b0, b1)],
            predecessors=[pred_v[pred_off[i]:pred_off[i + 1]] for i in range(b0, b1)],
            left_neighbor=left[b0:b1].copy(),
            right_neighbor=right[b0:b1].copy(),
            is_intersection=inter[b0:b1].copy(),
        )
        out.append(Scenario(
            scenario_id=rows["scenario_id"][r],
            dataset=rows["dataset"][r],
            source_file=rows["source_file"][r],
            source_ids=json.loads(rows["source_ids"][r]),
            sample_rate_hz=float(rows["sample_rate_hz"][r]),
            history_steps=int(rows["history_steps"][r]),
            future_steps=int(rows["future_steps"][r]),
            track_ids=ids,
            object_types=object_types[a0:a1],
            xy_m=np.stack([grab("x", np.float64), grab("y", np.float64)], axis=-1),
            heading_rad=grab("heading", np.float32),
            velocity_mps=np.stack([grab("vx", np.float32), grab("vy", np.float32)], axis=-1),
            valid=grab("valid", np.bool_),
            focal_index=ids.index(focal),
            lanes=lanes_map,
        ))
    return out
