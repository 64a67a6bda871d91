"""Argoverse 2 motion-forecasting adapter: scenario Parquet + log map JSON -> scenarios.

Input layout (the official one; ``DIR`` may be a split directory or any folder above it)::

    DIR/<id>/scenario_<id>.parquet        one row per (track, timestep), 110 steps at 10 Hz
    DIR/<id>/log_map_archive_<id>.json    lane_segments keyed by lane id, plus areas we ignore

The parquet is read with pyarrow and pivoted to ``[A, W]`` arrays by
:mod:`teachers.data.sources.pivot` (numpy index arithmetic, no per-row Python). Steps without a
row are invalid; ``observed`` must agree with AV2's history split (True exactly for timesteps
< 50). The focal track must be observed at the last
history step and at every future step. AV2 object types map onto
:data:`~teachers.data.formats.scenario.OBJECT_TYPES`; the four static kinds (static, background,
construction, riderless_bicycle) become ``static``.

Test split. A scenario parquet of the test split holds only the 50 observed steps. It imports
as a scenario *without a future*: its steps after the history are padded as unobserved
(``valid`` False, values 0) up to M + T, and ``source_ids`` holds ``"has_future": false``
(:data:`teachers.data.formats.scenario.HAS_FUTURE_KEY`;
:func:`~teachers.data.formats.scenario.has_future` reads it, and any scenario without the key
has a future). ``teachers predict`` and ``teachers predictions export --av2-submission`` work
on such scenarios; ``teachers evaluate`` refuses them with :class:`~teachers.errors.NoFutureError`.

Lane references. A log map archive is a crop of the city map, and the real sample shows what
that means: 8 of its 87 successor and 9 of its 88 predecessor references point at lanes outside
the archive, while all 42 left/right neighbour references resolve. So successor and predecessor
references that leave the archive are dropped and counted (logged at DEBUG per scenario and as
a total at INFO when the import ends; see :attr:`Argoverse2Adapter.external_refs_pruned`),
whereas a neighbour id that is not in the archive is a :class:`DanglingReferenceError`.
Lanes farther than ``lane_radius_m`` from the focal agent's last observed position are then
dropped, and every reference to a dropped lane is removed with it.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from teachers.data.formats.scenario import HAS_FUTURE_KEY, Scenario
from teachers.data.formats.shards import file_sha256
from teachers.data.sources.base import SourceAdapter, check_lane_radius_m
from teachers.data.sources.pivot import (
    check_finite,
    check_focal_window,
    encode_column,
    num_steps_of,
    pivot_rows,
    track_codes,
)
from teachers.data.view.lanes import LaneGraph
from teachers.errors import (
    ColumnTypeError,
    DanglingReferenceError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    TrackTooShortError,
)

logger = logging.getLogger(__name__)

AV2_SAMPLE_RATE_HZ = 10.0
AV2_HISTORY_STEPS = 50
AV2_FUTURE_STEPS = 60

#: AV2 object type -> :data:`teachers.data.formats.scenario.OBJECT_TYPES`.
AV2_OBJECT_TYPES: dict[str, str] = {
    "vehicle": "vehicle",
    "bus": "bus",
    "pedestrian": "pedestrian",
    "motorcyclist": "motorcyclist",
    "cyclist": "cyclist",
    "static": "static",
    "background": "static",
    "construction": "static",
    "riderless_bicycle": "static",
    "unknown": "unknown",
}


def _is_string_type(dtype: pa.DataType) -> bool:
    return bool(pa.types.is_string(dtype) or pa.types.is_large_string(dtype))


def _is_float_type(dtype: pa.DataType) -> bool:
    return bool(pa.types.is_floating(dtype))


def _is_int_type(dtype: pa.DataType) -> bool:
    return bool(pa.types.is_integer(dtype))


def _is_bool_type(dtype: pa.DataType) -> bool:
    return bool(pa.types.is_boolean(dtype))


#: Column -> (what the format prescribes, type test); the parquet may hold more columns.
AV2_COLUMNS: dict[str, tuple[str, Callable[[pa.DataType], bool]]] = {
    "observed": ("bool", _is_bool_type),
    "track_id": ("string", _is_string_type),
    "object_type": ("string", _is_string_type),
    "timestep": ("integer", _is_int_type),
    "position_x": ("floating point", _is_float_type),
    "position_y": ("floating point", _is_float_type),
    "heading": ("floating point", _is_float_type),
    "velocity_x": ("floating point", _is_float_type),
    "velocity_y": ("floating point", _is_float_type),
    "scenario_id": ("string", _is_string_type),
    "focal_track_id": ("string", _is_string_type),
    "city": ("string", _is_string_type),
}


# ----------------------------------------------------------------------------- lane maps


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


#: Lane field -> (what the format prescribes, test of one value, the values of one segment).
_LANE_FIELD_TYPES: dict[str, tuple[str, Callable[[Any], bool], Callable[[Any], list[Any]]]] = {
    "id": ("an integer lane id", _is_int, lambda seg: [seg["id"]]),
    "centerline": ("numbers x and y", _is_number,
                   lambda seg: [c for p in seg["centerline"] for c in (p["x"], p["y"])]),
    "successors": ("integer lane ids", _is_int, lambda seg: list(seg["successors"])),
    "predecessors": ("integer lane ids", _is_int, lambda seg: list(seg["predecessors"])),
    "left_neighbor_id": ("an integer lane id or null", lambda v: v is None or _is_int(v),
                         lambda seg: [seg["left_neighbor_id"]]),
    "right_neighbor_id": ("an integer lane id or null", lambda v: v is None or _is_int(v),
                          lambda seg: [seg["right_neighbor_id"]]),
    "is_intersection": ("true or false", lambda v: isinstance(v, bool),
                        lambda seg: [seg["is_intersection"]]),
}


def _lane_type_error(segments: dict[str, Any], field: str, where: str) -> ColumnTypeError:
    # Slow path, only once a vectorised check failed: find the lane that holds the bad value.
    what, is_ok, values_of = _LANE_FIELD_TYPES[field]
    for key, seg in segments.items():
        for value in values_of(seg):
            if not is_ok(value):
                return ColumnTypeError(f"{where}: lane {key} field {field!r} holds {value!r} "
                                       f"({type(value).__name__}), expected {what}")
    return ColumnTypeError(f"{where}: field {field!r} has values of the wrong type, expected "
                           f"{what}")


def _lane_format_error(segments: dict[str, Any], where: str) -> InputFormatError:
    # Slow path, only once the fast extraction failed: find the lane and the field at fault.
    for key, seg in segments.items():
        if not isinstance(seg, dict):
            return ColumnTypeError(f"{where}: lane {key} is a {type(seg).__name__}, expected "
                                   "a JSON object")
        for field in _LANE_FIELD_TYPES:
            if field not in seg:
                return InputFormatError(f"{where}: lane {key} lacks field {field!r}, expected "
                                        f"{', '.join(_LANE_FIELD_TYPES)}")
        for field in ("centerline", "successors", "predecessors"):
            if not isinstance(seg[field], list):
                return ColumnTypeError(f"{where}: lane {key} field {field!r} is a "
                                       f"{type(seg[field]).__name__}, expected a list")
        for point in seg["centerline"]:
            if not isinstance(point, dict) or "x" not in point or "y" not in point:
                return InputFormatError(f"{where}: lane {key} centerline point {point!r} lacks "
                                        "'x' or 'y', expected objects with x, y (and z)")
    return InputFormatError(f"{where}: lane_segments do not follow the AV2 format")


_POINT_XY = itemgetter("x", "y")


def _int_array(values: list[Any], field: str, segments: dict[str, Any], where: str
               ) -> np.ndarray:
    if not values:
        return np.zeros(0, np.int64)
    arr = np.array(values)
    # np.array turns [1, True] into ints and ["1", 2] into strings: both are format errors
    # (bool cannot be subclassed, so its type among the values' types finds every bool).
    if arr.dtype.kind not in "iu" or bool in set(map(type, values)):
        raise _lane_type_error(segments, field, where)
    return arr.astype(np.int64)


def av2_lane_graph(map_obj: Any, where: str) -> LaneGraph:
    """Lane graph of a parsed AV2 ``log_map_archive_*.json``.

    Args:
        map_obj: The parsed JSON document.
        where: The map file and scenario, for messages.

    Returns:
        The checked graph (see :meth:`~teachers.data.view.lanes.LaneGraph.build`).

    Raises:
        InputFormatError: The document lacks ``lane_segments`` or a lane lacks a field.
        ColumnTypeError: A lane field has the wrong JSON type.
    """
    if not isinstance(map_obj, dict) or not isinstance(map_obj.get("lane_segments"), dict):
        found = type(map_obj.get("lane_segments")).__name__ if isinstance(map_obj, dict) else \
            type(map_obj).__name__
        raise InputFormatError(f"{where}: expected a JSON object with a 'lane_segments' object "
                               f"keyed by lane id, found {found}")
    segments: dict[str, Any] = map_obj["lane_segments"]
    segs = list(segments.values())
    try:
        # One comprehension per field: several times faster than one loop over lanes.
        keys = [seg["id"] for seg in segs]
        lines = [seg["centerline"] for seg in segs]
        n_points = [len(line) for line in lines]
        # (x, y) of every point by C-level iteration, then flattened: x0, y0, x1, y1, ...
        coords = list(chain.from_iterable(map(_POINT_XY, chain.from_iterable(lines))))
        succ_lists = [seg["successors"] for seg in segs]
        pred_lists = [seg["predecessors"] for seg in segs]
        succ = list(chain.from_iterable(succ_lists))
        pred = list(chain.from_iterable(pred_lists))
        n_succ = [len(refs) for refs in succ_lists]
        n_pred = [len(refs) for refs in pred_lists]
        left = [seg["left_neighbor_id"] for seg in segs]
        right = [seg["right_neighbor_id"] for seg in segs]
        inter = [seg["is_intersection"] for seg in segs]
    except (KeyError, TypeError) as err:
        raise _lane_format_error(segments, where) from err
    # JSON numbers only (bool is an int subclass and strings would convert silently).
    if not set(map(type, coords)) <= {float, int}:
        raise _lane_type_error(segments, "centerline", where)
    if keys != [int(k) if k.lstrip("-").isdigit() else k for k in segments]:
        key, lane_id = next((k, v) for k, v in zip(segments, keys, strict=True)
                            if str(v) != k or not _is_int(v))
        raise InputFormatError(f"{where}: lane segment keyed {key} has id {lane_id!r}, "
                               "expected the key and the integer id to agree")
    lane_ids = _int_array(keys, "id", segments, where)
    for field, values in (("left_neighbor_id", left), ("right_neighbor_id", right)):
        # Exact types first (what a JSON decoder makes); the slow test admits int subclasses.
        if not set(map(type, values)) <= {int, type(None)} and \
                not all(v is None or _is_int(v) for v in values):
            raise _lane_type_error(segments, field, where)
    if not set(map(type, inter)) <= {bool}:
        raise _lane_type_error(segments, "is_intersection", where)
    return LaneGraph.build(
        where,
        lane_ids,
        np.array(coords, np.float64).reshape(-1, 2),
        np.array(n_points, np.int64),
        _int_array(succ, "successors", segments, where),
        np.array(n_succ, np.int64),
        _int_array(pred, "predecessors", segments, where),
        np.array(n_pred, np.int64),
        np.array([-1 if v is None else v for v in left], np.int64),
        np.array([-1 if v is None else v for v in right], np.int64),
        np.array(inter, np.bool_),
    )


# ----------------------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Argoverse2Config:
    """Settings of the Argoverse 2 import.

    Attributes:
        root: Directory searched (recursively) for ``scenario_<id>.parquet`` files.
        lane_radius_m: Keep lanes with a centerline point within this distance of the focal
            agent's last observed position, metres.
        history_steps: M, observed steps (50 in AV2).
        future_steps: T, steps to predict (60 in AV2).
    """

    root: Path
    lane_radius_m: float = 100.0
    history_steps: int = AV2_HISTORY_STEPS
    future_steps: int = AV2_FUTURE_STEPS


#: The string columns, read as dictionary arrays: the parquet stores them dictionary-encoded,
#: and its dictionary and indices are already the per-track codes the reader needs.
AV2_STRING_COLUMNS = tuple(name for name, (what, _) in AV2_COLUMNS.items() if what == "string")


def _av2_schema_fault(schema: pa.Schema, where: str) -> InputFormatError | None:
    # The first column that is missing or of another type than AV2_COLUMNS prescribes.
    names = set(schema.names)
    for name, (expected, is_type) in AV2_COLUMNS.items():
        if name not in names:
            return MissingColumnError(f"{where}: missing column {name!r} ({expected}); the "
                                      f"file has {schema.names}")
        dtype = schema.field(name).type
        value_type = dtype.value_type if pa.types.is_dictionary(dtype) else dtype
        if not is_type(value_type):
            return ColumnTypeError(f"{where}: column {name!r} has type {dtype}, expected "
                                   f"{expected}")
    return None


def _open_parquet(path: Path, where: str, read_dictionary: tuple[str, ...] | None = None
                  ) -> pq.ParquetFile:
    # KeyError (not caught): read_dictionary names a column the file lacks.
    try:
        return pq.ParquetFile(path, pre_buffer=False, read_dictionary=read_dictionary)
    except (pa.ArrowException, OSError) as err:
        raise InputFormatError(f"{where}: not a readable Parquet file ({err})") from err


def read_av2_columns(path: Path, scenario_id: str) -> dict[str, pa.Array]:
    """Read the AV2 columns of a scenario parquet, checking names, types and nulls.

    Args:
        path: ``scenario_<id>.parquet``.
        scenario_id: The id in the file name, for messages.

    Returns:
        Column name -> one contiguous array, for exactly the columns of :data:`AV2_COLUMNS`;
        the string columns (:data:`AV2_STRING_COLUMNS`) as dictionary arrays of strings where
        the file's schema allows it, plain string arrays otherwise.

    Raises:
        InputFormatError: The file is not readable Parquet.
        MissingColumnError: A required column is absent.
        ColumnTypeError: A column has another type.
        InvalidValueError: A required column holds nulls.
    """
    where = f"{path}: scenario {scenario_id}"
    # Fast path: strings read as dictionaries (no string array is built). Where the file does
    # not fit it (a column missing or of another type), the plain schema names the fault.
    try:
        parquet = _open_parquet(path, where, AV2_STRING_COLUMNS)
        fits = _av2_schema_fault(parquet.schema_arrow, where) is None
    except KeyError:
        fits = False
    if not fits:
        parquet = _open_parquet(path, where)
        fault = _av2_schema_fault(parquet.schema_arrow, where)
        if fault is not None:
            raise fault
    try:
        table = parquet.read(columns=list(AV2_COLUMNS), use_threads=False)
    except (pa.ArrowException, OSError) as err:
        raise InputFormatError(f"{where}: truncated or corrupt Parquet data ({err})") from err
    cols = {}
    for name, chunked in zip(table.column_names, table.columns, strict=True):
        col = chunked.chunk(0) if chunked.num_chunks == 1 else chunked.combine_chunks()
        if pa.types.is_dictionary(col.type) and (name not in AV2_STRING_COLUMNS
                                                 or col.dictionary.null_count):
            col = col.dictionary_decode()  # (a null in the dictionary: counted as a null row)
        cols[name] = col
    for name, col in cols.items():
        if col.null_count:
            row = int(np.argmax(col.is_null().to_numpy(zero_copy_only=False)))
            track, step = cols["track_id"][row].as_py(), cols["timestep"][row].as_py()
            raise InvalidValueError(f"{where}: column {name!r} holds {col.null_count} null "
                                    f"value(s), the first at row {row} (track {track}, timestep "
                                    f"{step}), expected none")
    return cols


def _constant(col: pa.Array, name: str, where: str) -> str:
    if pa.types.is_dictionary(col.type):
        if len(col.dictionary) == 1:  # and no nulls (refused before): one value throughout
            return str(col.dictionary[0].as_py())
        col = col.dictionary_decode()
    value = col[0].as_py()
    # Equal to itself shifted by one row <=> one value throughout; 10x cheaper than pc.equal.
    if not col.slice(1).equals(col.slice(0, len(col) - 1)):
        other = pc.filter(col, pc.not_equal(col, value))[0].as_py()
        raise InvalidValueError(f"{where}: column {name!r} holds {value!r} and {other!r}, "
                                "expected one value per scenario")
    return str(value)


def load_av2_scenario(parquet_path: Path, map_path: Path, config: Argoverse2Config,
                      source_file: str | None = None) -> tuple[Scenario, int]:
    """Read one AV2 scenario and its log map archive.

    Args:
        parquet_path: ``scenario_<id>.parquet``.
        map_path: ``log_map_archive_<id>.json``.
        config: The import settings (M, T, lane radius).
        source_file: Name stored as the scenario's source file; ``parquet_path`` by default.

    Returns:
        The validated scenario and the number of successor/predecessor references to lanes
        outside the map archive that were dropped.

    Raises:
        InputFormatError: Any of its subclasses, naming the file, scenario and track or lane.
    """
    scenario_id = parquet_path.name.removeprefix("scenario_").removesuffix(".parquet")
    where = f"{parquet_path}: scenario {scenario_id}"
    cols = read_av2_columns(parquet_path, scenario_id)
    if len(cols["track_id"]) == 0:
        raise EmptyInputError(f"{where}: the parquet holds no rows, expected one per track and "
                              "timestep")
    file_id = _constant(cols["scenario_id"], "scenario_id", where)
    if file_id != scenario_id:
        raise InputFormatError(f"{where}: column scenario_id holds {file_id!r}, expected the id "
                               f"in the file name, {scenario_id!r}")
    focal_id = _constant(cols["focal_track_id"], "focal_track_id", where)
    city = _constant(cols["city"], "city", where)

    track_ids, track_of_row = encode_column(cols["track_id"])
    step_of_row = cols["timestep"].to_numpy().astype(np.int64)
    hist, fut = config.history_steps, config.future_steps

    num_steps = num_steps_of(step_of_row, track_of_row, track_ids, where, "timestep")
    # The test split holds the observed steps only: no future to check, padded below.
    future = not (num_steps == AV2_HISTORY_STEPS and hist <= AV2_HISTORY_STEPS)
    if future and num_steps < hist + fut:
        raise TrackTooShortError(f"{where}: timesteps span {num_steps} steps, expected at least "
                                 f"M + T = {hist + fut} (history {hist} + future {fut})")
    # ``observed`` marks AV2's own history split, whatever M this import uses.
    observed = cols["observed"].to_numpy(zero_copy_only=False)
    wrong = observed != (step_of_row < AV2_HISTORY_STEPS)
    if wrong.any():
        row = int(np.argmax(wrong))
        raise InvalidValueError(f"{where}: track {track_ids[track_of_row[row]]} timestep "
                                f"{int(step_of_row[row])} has observed={bool(observed[row])}, "
                                "expected observed exactly for the AV2 history timesteps "
                                f"< {AV2_HISTORY_STEPS}")

    values = {name: cols[name].to_numpy().astype(np.float64, copy=False) for name in
              ("position_x", "position_y", "heading", "velocity_x", "velocity_y")}
    valid, pivoted = pivot_rows(
        track_of_row, step_of_row, track_ids, num_steps,
        {"xy": (np.stack([values["position_x"], values["position_y"]], axis=1), np.float64),
         "heading": (values["heading"], np.float32),
         "velocity": (np.stack([values["velocity_x"], values["velocity_y"]], axis=1),
                      np.float32)},
        where, "timestep")
    check_finite(values, track_of_row, track_ids, where,
                 lambda row: f"at timestep {int(step_of_row[row])}")

    type_names, type_of_row = encode_column(cols["object_type"])
    type_of_track = track_codes(type_of_row, track_of_row, type_names, track_ids, "object_type",
                                where, AV2_OBJECT_TYPES)
    object_types = [AV2_OBJECT_TYPES[type_names[c]] for c in type_of_track.tolist()]

    xy, heading_steps, velocity_steps = pivoted["xy"], pivoted["heading"], pivoted["velocity"]
    if not future:
        pad = max(hist + fut - num_steps, 0)
        valid = np.pad(valid, ((0, 0), (0, pad)))
        xy = np.pad(xy, ((0, 0), (0, pad), (0, 0)))
        heading_steps = np.pad(heading_steps, ((0, 0), (0, pad)))
        velocity_steps = np.pad(velocity_steps, ((0, 0), (0, pad), (0, 0)))

    if focal_id not in track_ids:
        raise DanglingReferenceError(f"{where}: focal_track_id {focal_id} has no rows, expected "
                                     "the focal track among the tracks")
    focal = track_ids.index(focal_id)
    check_focal_window(valid, focal, focal_id, hist, fut, where, step_name="timestep",
                       with_future=future)

    map_where = f"{map_path}: scenario {scenario_id}"
    try:
        # orjson: the map archive is most of a scenario's bytes, and its decoding most of the
        # import's time; orjson decodes it about 3x faster than json, to the same values.
        raw = map_path.read_bytes()
        try:
            map_obj = orjson.loads(raw)
        except orjson.JSONDecodeError:
            # NaN and Infinity are not JSON, but the standard decoder reads them, and then the
            # lane checks name the lane and the bad value instead of a character position.
            map_obj = json.loads(raw)
    except FileNotFoundError as err:
        raise InputFormatError(f"{where}: no log map archive {map_path.name} beside it, "
                               "expected one per scenario") from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputFormatError(f"{map_where}: not valid JSON ({err})") from err
    graph = av2_lane_graph(map_obj, map_where)
    lanes = graph.crop(xy[focal, hist - 1], config.lane_radius_m)
    if graph.external_refs_pruned:
        logger.debug("%s: dropped %d successor/predecessor reference(s) to lanes outside the "
                     "archive", map_where, graph.external_refs_pruned)
    scenario = Scenario(
        scenario_id=scenario_id,
        dataset="av2",
        source_file=source_file if source_file is not None else os.path.realpath(parquet_path),
        source_ids={"scenario_id": scenario_id, "city": city,
                    **({} if future else {HAS_FUTURE_KEY: False})},
        sample_rate_hz=AV2_SAMPLE_RATE_HZ,
        history_steps=hist,
        future_steps=fut,
        track_ids=track_ids,
        object_types=object_types,
        xy_m=xy,
        heading_rad=heading_steps,
        velocity_mps=velocity_steps,
        valid=valid,
        focal_index=focal,
        lanes=lanes,
    )
    return scenario, graph.external_refs_pruned


class Argoverse2Adapter(SourceAdapter):
    """Argoverse 2 motion forecasting: one scenario per ``scenario_<id>.parquet``.

    Attributes:
        external_refs_pruned: Successor/predecessor references to lanes outside their map
            archive dropped so far (see the module docstring).
    """

    name = "av2"

    def __init__(self, config: Argoverse2Config) -> None:
        """Set up the adapter.

        Args:
            config: Root directory and settings; checked here.

        Raises:
            InvalidValueError: A setting is out of range.
        """
        check_lane_radius_m(config.lane_radius_m)
        if config.history_steps < 1 or config.future_steps < 1:
            raise InvalidValueError(f"history_steps={config.history_steps}, future_steps="
                                    f"{config.future_steps}, expected both >= 1")
        self.cfg = config
        self.external_refs_pruned = 0
        self._pairs: list[tuple[Path, Path]] | None = None

    def scenario_files(self) -> list[tuple[Path, Path]]:
        """(parquet, map JSON) per scenario, sorted by path.

        Raises:
            EmptyInputError: The root holds no ``scenario_*.parquet`` file.
            InputFormatError: The root is not a directory or a map file is missing.
        """
        if self._pairs is None:
            root = self.cfg.root
            if not root.is_dir():
                raise InputFormatError(f"{root}: not a directory, expected the AV2 scenario "
                                       "directory")
            pairs = []
            for parquet in sorted(root.rglob("scenario_*.parquet")):
                sid = parquet.name.removeprefix("scenario_").removesuffix(".parquet")
                map_path = parquet.with_name(f"log_map_archive_{sid}.json")
                if not map_path.is_file():
                    raise InputFormatError(f"{parquet}: scenario {sid} has no {map_path.name} "
                                           "beside it, expected one log map archive per scenario")
                pairs.append((parquet, map_path))
            if not pairs:
                raise EmptyInputError(f"{root}: no scenario_<id>.parquet files found (searched "
                                      "recursively), expected the AV2 layout <id>/scenario_<id>"
                                      ".parquet + <id>/log_map_archive_<id>.json")
            self._pairs = pairs
        return self._pairs

    def input_files(self) -> list[Path]:
        """Every scenario parquet and map JSON, sorted."""
        return [p for pair in self.scenario_files() for p in pair]

    def input_paths(self) -> dict[str, Path]:
        """The root directory."""
        return {"root": self.cfg.root}

    def input_fingerprints(self) -> dict[str, str]:
        """Path relative to the root -> sha256 (names alone may repeat across splits)."""
        return {p.relative_to(self.cfg.root).as_posix(): file_sha256(p)
                for p in self.input_files()}

    def config(self) -> dict[str, Any]:
        """Settings that change the output (the root path does not)."""
        return {"lane_radius_m": self.cfg.lane_radius_m,
                "history_steps": self.cfg.history_steps,
                "future_steps": self.cfg.future_steps}

    def expected_count(self) -> int:
        """Number of scenario files."""
        return len(self.scenario_files())

    def scenarios(self) -> Iterator[Scenario]:
        """Yield one scenario per parquet, in path order.

        Raises:
            InputFormatError: Any of its subclasses on the first bad file.
        """
        affected = 0
        for parquet, map_path in self.scenario_files():
            scenario, pruned = load_av2_scenario(parquet, map_path, self.cfg)
            self.external_refs_pruned += pruned
            affected += pruned > 0
            yield scenario
        logger.info("av2: dropped %d successor/predecessor reference(s) to lanes outside their "
                    "log map archive in %d of %d scenario(s)", self.external_refs_pruned,
                    affected, len(self.scenario_files()))
