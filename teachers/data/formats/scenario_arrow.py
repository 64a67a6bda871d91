"""The versioned Arrow schema of scenario shards, and scenarios to and from Arrow tables.

The types are :mod:`teachers.data.formats.scenario`; writing and reading whole shard sets
(manifests, atomic writes) is :mod:`teachers.data.formats.shards`.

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
        object_type  string        one of scenario.OBJECT_TYPES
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

One optional column, written only in a shard that holds a scenario with box sizes (WOMD), so a
shard of any other source has exactly the bytes it had before the column existed, and readers
of this schema that check the columns above read it too::

    boxes            list<struct>  (null for a scenario without boxes) one per track, in
                                   ``tracks`` order:
        length       list<float32> metres, the box's extent along the heading, W entries
        width        list<float32> metres, across the heading, W entries

Values of invalid steps are 0 and must be ignored. The schema version is stored in the Parquet
key-value metadata under ``teachers.schema_version`` and in the shard set's manifest.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa

from teachers.data.formats.scenario import LaneMap, Scenario
from teachers.errors import (
    DanglingReferenceError,
    SchemaError,
    SchemaVersionError,
    TeachersError,
)

SCHEMA_VERSION = 1
SCHEMA_VERSION_KEY = b"teachers.schema_version"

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
_BOX_TYPE = pa.struct([("length", pa.list_(pa.float32())), ("width", pa.list_(pa.float32()))])
#: The optional box column (see the module docstring); not part of :data:`SCENARIO_SCHEMA`.
BOXES_FIELD = pa.field("boxes", pa.list_(_BOX_TYPE))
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
    if not any(sc.has_boxes for sc in scenarios):
        return pa.Table.from_arrays(columns, schema=SCENARIO_SCHEMA)
    return pa.Table.from_arrays([*columns, _boxes_column(scenarios, n_tracks)],
                                schema=SCENARIO_SCHEMA.append(BOXES_FIELD))


def _boxes_column(scenarios: list[Scenario], n_tracks: np.ndarray) -> pa.ListArray:
    """The ``boxes`` column: one list per scenario, null where a scenario has no boxes."""
    boxed = [sc for sc in scenarios if sc.has_boxes]
    step_len = np.concatenate([np.full(sc.num_agents, sc.num_steps, np.int64) for sc in boxed])

    def sizes(name: str) -> pa.ListArray:
        flat = _concat([np.asarray(getattr(sc, name), np.float32).reshape(-1) for sc in boxed],
                       np.float32)
        return _list_array(flat, step_len, pa.float32())

    struct = pa.StructArray.from_arrays([sizes("length_m"), sizes("width_m")],
                                        fields=list(_BOX_TYPE))
    has = np.array([sc.has_boxes for sc in scenarios], np.bool_)
    offsets = _offsets_of(np.where(has, n_tracks, 0))
    return pa.ListArray.from_arrays(offsets, struct, mask=pa.array(~has))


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
    if BOXES_FIELD.name in schema.names and schema.field(BOXES_FIELD.name).type != \
            BOXES_FIELD.type:
        raise SchemaError(f"{where}: column {BOXES_FIELD.name!r} has type "
                          f"{schema.field(BOXES_FIELD.name).type}, expected {BOXES_FIELD.type}")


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
    boxes = _read_boxes(col.get(BOXES_FIELD.name), t_off, step_off, rows["scenario_id"],
                        track_ids, where)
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
        try:
            scenario = Scenario(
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
                **_boxes_of_row(boxes, r, hi - lo, (a1 - a0, s)),
            )
        except TeachersError as err:
            # Scenario.validate names the scenario's source file: name the shard as well
            raise type(err)(f"{where}: {err}") from err
        out.append(scenario)
    return out


#: Per row of a table: whether it has boxes, and where its first track's lengths and widths
#: start in the flat arrays of every length and width (None for a table without the column).
_Boxes = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None


def _read_boxes(column: pa.ListArray | None, t_off: np.ndarray, step_off: np.ndarray,
                scenario_ids: list[str], track_ids: list[str], where: str) -> _Boxes:
    """The ``boxes`` column's arrays, checked to have W sizes for every track of a row.

    Raises:
        SchemaError: A row's boxes are not one per track, or a track's not one per step;
            names the shard, scenario and track.
    """
    if column is None:
        return None
    has = ~np.asarray(column.is_null().to_numpy(zero_copy_only=False), np.bool_)
    b_off = _offsets(column)
    length, width = (_values(column).field(i) for i in range(2))
    tracks_per_row = np.diff(t_off)
    boxes_per_row = np.diff(b_off)
    bad = has & (boxes_per_row != tracks_per_row)
    if bad.any():
        r = int(np.argmax(bad))
        raise SchemaError(f"{where}: scenario {scenario_ids[r]} has {int(boxes_per_row[r])} "
                          f"boxes for {int(tracks_per_row[r])} tracks, expected one per track")
    boxed_tracks = np.flatnonzero(np.repeat(has, tracks_per_row))  # their indices in ``tracks``
    steps = np.diff(step_off)[boxed_tracks]
    for name, sizes in (("length", length), ("width", width)):
        mismatch = (np.diff(_offsets(sizes)) != steps) | np.asarray(
            sizes.is_null().to_numpy(zero_copy_only=False), np.bool_)
        if mismatch.any():
            i = int(np.argmax(mismatch))
            track = int(boxed_tracks[i])
            r = int(np.searchsorted(t_off, track, side="right")) - 1
            raise SchemaError(f"{where}: scenario {scenario_ids[r]} track {track_ids[track]} "
                              f"has {int(np.diff(_offsets(sizes))[i])} box {name}s (or null) "
                              f"for {int(steps[i])} steps, expected one per step")
    lengths = np.asarray(_values(length).to_numpy(zero_copy_only=False), np.float32)
    widths = np.asarray(_values(width).to_numpy(zero_copy_only=False), np.float32)
    return has, _offsets(length)[b_off], _offsets(width)[b_off], lengths, widths


def _boxes_of_row(boxes: _Boxes, row: int, size: int, shape: tuple[int, int]
                  ) -> dict[str, np.ndarray]:
    """``length_m`` and ``width_m`` (``shape`` = ``[A, W]``, ``size`` = A W) of one row.

    Empty where the row has none.
    """
    if boxes is None or not boxes[0][row]:
        return {}
    _, length_at, width_at, lengths, widths = boxes
    return {"length_m": lengths[length_at[row]:length_at[row] + size].reshape(shape),
            "width_m": widths[width_at[row]:width_at[row] + size].reshape(shape)}
