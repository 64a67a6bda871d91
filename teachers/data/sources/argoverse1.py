"""Argoverse 1 forecasting adapter: one CSV per scenario, optional city vector maps.

CSV columns ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``, 50 sweeps at about 10 Hz
(history 20, future 30). Step ``i`` is the file's ``i``-th distinct timestamp (as the official
loader numbers them: real sweeps are 0.09 .. 0.135 s apart, not 0.1 s); a track without a row
at a step is invalid there. ``OBJECT_TYPE`` ``AGENT``
marks the focal track (exactly one); ``AGENT``, ``AV`` and ``OTHERS`` are all vehicles.

AV1 gives positions only, so velocity and heading are derived by
:func:`kinematics_from_positions` from the current and earlier steps only (backward
differences, a trailing moving average, heading held where the agent is nearly still): what a
window observes never depends on its future.

Lanes come from the Argoverse 1 vector maps, ``pruned_argoverse_<CITY>_<id>_vector_map.xml``
(OSM-like ``node`` elements with ``x``/``y`` and ``way`` elements with a ``lane_id``
attribute, ``nd`` refs and ``tag`` k/v pairs), one per city, loaded once per city and cropped to
``lane_radius_m`` around the focal agent's last observed position. References follow the
Argoverse 2 policy (see :mod:`teachers.data.sources.argoverse2`): successors/predecessors outside
the file are dropped and counted, an unknown neighbour id or node ref is an error. No real AV1 map
was available to check that policy against. Without a map directory every scenario is
lane-free and a warning says so.
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from teachers.data.formats.scenario import LaneMap, Scenario
from teachers.data.formats.shards import file_sha256
from teachers.data.geometry import vector_length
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
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    TrackTooShortError,
)

logger = logging.getLogger(__name__)

AV1_SAMPLE_RATE_HZ = 10.0
AV1_HISTORY_STEPS = 20
AV1_FUTURE_STEPS = 30
AV1_FOCAL_TYPE = "AGENT"

#: AV1 OBJECT_TYPE -> :data:`teachers.data.formats.scenario.OBJECT_TYPES`.
AV1_OBJECT_TYPES: dict[str, str] = {"AGENT": "vehicle", "AV": "vehicle", "OTHERS": "vehicle"}

#: Column -> Arrow type the CSV reader converts it to.
AV1_COLUMNS: dict[str, pa.DataType] = {
    "TIMESTAMP": pa.float64(),
    "TRACK_ID": pa.string(),
    "OBJECT_TYPE": pa.string(),
    "X": pa.float64(),
    "Y": pa.float64(),
    "CITY_NAME": pa.string(),
}

MAP_FILE_PATTERN = re.compile(r"pruned_argoverse_(?P<city>[A-Za-z]+)_(?P<map_id>\d+)"
                              r"_vector_map\.xml")


# ----------------------------------------------------------------------------- kinematics


def kinematics_from_positions(
    xy_m: np.ndarray,
    valid: np.ndarray,
    dt_s: float,
    smooth_steps: int = 5,
    min_speed_mps: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and heading of ``A`` tracks from their positions alone, causally.

    Nothing at a step depends on a later step, so what a window observes never reads its
    future: velocity at step ``t`` is the backward difference ``(xy[t] - xy[t-1]) / dt`` where
    both steps are valid (a track's first step, and the first step after a gap, have none and
    get 0), averaged over the trailing window of ``smooth_steps`` steps ``t - smooth + 1 .. t``
    that have one. Heading is the direction of that velocity where the speed reaches
    ``min_speed_mps``; elsewhere the heading of the nearest earlier such step is held, and 0
    before a track's first such step.

    Args:
        xy_m: ``[A, W, 2]`` positions, metres; values at invalid steps are ignored.
        valid: ``[A, W]`` bool.
        dt_s: Time between steps, seconds.
        smooth_steps: Length of the trailing window, steps >= 1 (1: no smoothing).
        min_speed_mps: Speed below which heading is held, metres per second.

    Returns:
        ``velocity_mps`` ``[A, W, 2]`` float64 and ``heading_rad`` ``[A, W]`` float64, both 0
        at invalid steps.
    """
    num_tracks, num_steps = valid.shape
    xy = np.where(valid[..., None], xy_m, 0.0)
    has = np.zeros((num_tracks, num_steps), bool)
    has[:, 1:] = valid[:, 1:] & valid[:, :-1]                    # step t has t - 1
    raw = np.zeros((num_tracks, num_steps, 2))
    raw[:, 1:] = (xy[:, 1:] - xy[:, :-1]) / dt_s
    raw *= has[..., None]

    width = max(int(smooth_steps), 1)
    cum_w = np.cumsum(np.pad(has.astype(np.float64), ((0, 0), (width, 0))), axis=1)
    cum_v = np.cumsum(np.pad(raw, ((0, 0), (width, 0), (0, 0))), axis=1)
    win_w = cum_w[:, width:] - cum_w[:, :-width]                 # steps t - width + 1 .. t
    win_v = cum_v[:, width:] - cum_v[:, :-width]
    velocity = np.where(has[..., None], win_v / np.maximum(win_w, 1e-12)[..., None], 0.0)

    moving = has & (vector_length(velocity) >= min_speed_mps)
    steps = np.broadcast_to(np.arange(num_steps), (num_tracks, num_steps))
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=1)
    direction = np.arctan2(velocity[..., 1], velocity[..., 0])
    heading = np.take_along_axis(direction, np.maximum(last, 0), axis=1)
    heading = np.where(valid & (last >= 0), heading, 0.0)
    return velocity, heading


#: Sweeps of a real AV1 file are 0.09 .. 0.135 s apart; a file whose median gap between
#: distinct timestamps leaves this range is not a 10 Hz recording (or is not in seconds).
AV1_MEDIAN_GAP_RANGE_S = (0.05, 0.2)


def steps_of_timestamps(times_s: np.ndarray, where: str) -> np.ndarray:
    """Step of every row: the rank of its timestamp among the file's distinct timestamps.

    Argoverse 1 sweeps are not stamped every 0.1 s exactly (gaps of 0.09 .. 0.135 s); the
    official loader and AV1 forecasters number the distinct timestamps, the i-th being step i,
    so the 20th sweep ends the history whatever the gaps.

    Args:
        times_s: ``[R]`` finite timestamps of the rows, seconds.
        where: File and scenario, for the message.

    Returns:
        ``[R]`` int64 steps.

    Raises:
        InvalidValueError: The median gap between distinct timestamps is outside
            :data:`AV1_MEDIAN_GAP_RANGE_S` (not a 10 Hz recording, or not seconds).
    """
    distinct, step_of_row = np.unique(np.asarray(times_s, np.float64), return_inverse=True)
    if distinct.size >= 2:
        gap = float(np.median(np.diff(distinct)))
        low, high = AV1_MEDIAN_GAP_RANGE_S
        if not low <= gap <= high:
            raise InvalidValueError(
                f"{where}: the median gap between distinct TIMESTAMPs is {gap:.3g} s, expected "
                f"{low:g} .. {high:g} s (Argoverse 1 is recorded at 10 Hz, in seconds)")
    return step_of_row.reshape(-1).astype(np.int64)


# ----------------------------------------------------------------------------- vector maps


def _bool_tag(value: str, key: str, where: str) -> bool:
    if value not in ("True", "False"):
        raise InvalidValueError(f"{where}: tag {key}={value!r}, expected 'True' or 'False'")
    return value == "True"


def read_av1_vector_map(path: Path) -> LaneGraph:
    """Parse one Argoverse 1 vector-map XML into a lane graph.

    Args:
        path: ``pruned_argoverse_<CITY>_<id>_vector_map.xml``.

    Returns:
        The checked graph (lane ids are the ``lane_id`` attributes).

    Raises:
        InputFormatError: The XML is malformed or an element lacks a field.
        DanglingReferenceError: A way refers to an unknown node or neighbour lane.
    """
    where = str(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        raise InputFormatError(f"{where}: not a readable vector-map XML ({err})") from err
    node_index: dict[int, int] = {}
    node_xy: list[tuple[float, float]] = []
    lane_ids: list[int] = []
    node_refs: list[int] = []
    n_points, succ, n_succ, pred, n_pred = [], [], [], [], []
    left, right, inter = [], [], []
    for child in root:
        try:
            if child.tag == "node":
                node_index[int(child.attrib["id"])] = len(node_xy)
                node_xy.append((float(child.attrib["x"]), float(child.attrib["y"])))
                continue
            if child.tag != "way":
                raise InputFormatError(f"{where}: unknown element <{child.tag}>, expected only "
                                       "<node> and <way>")
            lane = int(child.attrib["lane_id"])
        except KeyError as err:
            raise InputFormatError(f"{where}: <{child.tag}> lacks attribute {err.args[0]!r}, "
                                   "expected node id/x/y and way lane_id") from err
        except ValueError as err:
            raise ColumnTypeError(f"{where}: <{child.tag} {child.attrib}> has a non-numeric "
                                  f"attribute ({err})") from err
        lane_where = f"{where}: lane {lane}"
        tags: dict[str, str] = {}
        lane_succ, lane_pred, refs = [], [], []
        try:
            for element in child:
                if element.tag == "nd":
                    refs.append(int(element.attrib["ref"]))
                elif element.tag == "tag":
                    key, value = element.attrib["k"], element.attrib["v"]
                    if key == "successor":
                        lane_succ.append(int(value))
                    elif key == "predecessor":
                        lane_pred.append(int(value))
                    else:
                        tags[key] = value
        except KeyError as err:
            raise InputFormatError(f"{lane_where}: a child lacks attribute {err.args[0]!r}, "
                                   "expected <nd ref=...> and <tag k=... v=...>") from err
        except ValueError as err:
            raise ColumnTypeError(f"{lane_where}: a node ref or successor/predecessor is not an "
                                  f"integer ({err})") from err
        for key in ("is_intersection", "l_neighbor_id", "r_neighbor_id"):
            if key not in tags:
                raise InputFormatError(f"{lane_where}: lacks tag {key!r}")
        neighbors = []
        for key in ("l_neighbor_id", "r_neighbor_id"):
            value = tags[key]
            if value == "None":
                neighbors.append(-1)
                continue
            try:
                neighbors.append(int(value))
            except ValueError as err:
                raise ColumnTypeError(f"{lane_where}: tag {key}={value!r}, expected a lane id "
                                      "or 'None'") from err
        lane_ids.append(lane)
        node_refs.extend(refs)
        n_points.append(len(refs))
        succ.extend(lane_succ)
        n_succ.append(len(lane_succ))
        pred.extend(lane_pred)
        n_pred.append(len(lane_pred))
        left.append(neighbors[0])
        right.append(neighbors[1])
        inter.append(_bool_tag(tags["is_intersection"], "is_intersection", lane_where))
    try:
        point_rows = [node_index[ref] for ref in node_refs]
    except KeyError as err:
        owner = lane_ids[int(np.searchsorted(np.cumsum(n_points), node_refs.index(err.args[0]),
                                             side="right"))]
        raise DanglingReferenceError(f"{where}: lane {owner} refers to node {err.args[0]}, "
                                     "which is not a <node> of the file") from err
    nodes = np.array(node_xy, np.float64).reshape(-1, 2)
    return LaneGraph.build(
        where,
        np.array(lane_ids, np.int64),
        nodes[np.array(point_rows, np.int64)] if point_rows else np.zeros((0, 2)),
        np.array(n_points, np.int64),
        np.array(succ, np.int64),
        np.array(n_succ, np.int64),
        np.array(pred, np.int64),
        np.array(n_pred, np.int64),
        np.array(left, np.int64),
        np.array(right, np.int64),
        np.array(inter, np.bool_),
    )


# ----------------------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Argoverse1Config:
    """Settings of the Argoverse 1 import.

    Attributes:
        root: Directory searched (recursively) for ``*.csv`` scenario files.
        map_dir: Directory of ``pruned_argoverse_<CITY>_<id>_vector_map.xml``; None for
            lane-free scenarios.
        lane_radius_m: Keep lanes with a centerline point within this distance of the focal
            agent's last observed position, metres.
        history_steps: M, observed steps (20 in AV1).
        future_steps: T, steps to predict (30 in AV1).
        smooth_steps: Trailing window of the velocity moving average, steps.
        min_speed_mps: Below this speed heading is held, metres per second.
    """

    root: Path
    map_dir: Path | None = None
    lane_radius_m: float = 100.0
    history_steps: int = AV1_HISTORY_STEPS
    future_steps: int = AV1_FUTURE_STEPS
    smooth_steps: int = 5
    min_speed_mps: float = 0.5


def find_vector_maps(map_dir: Path) -> dict[str, Path]:
    """City code -> vector-map XML in ``map_dir``.

    Raises:
        EmptyInputError: The directory holds no vector-map XML.
        DuplicateIdError: Two files claim the same city.
    """
    maps: dict[str, Path] = {}
    for path in sorted(map_dir.glob("pruned_argoverse_*_vector_map.xml")):
        match = MAP_FILE_PATTERN.fullmatch(path.name)
        if match is None:
            raise InputFormatError(f"{path}: expected the name pruned_argoverse_<CITY>_<id>"
                                   "_vector_map.xml")
        city = match["city"]
        if city in maps:
            raise DuplicateIdError(f"{map_dir}: two vector maps for city {city}: "
                                   f"{maps[city].name} and {path.name}, expected one per city")
        maps[city] = path
    if not maps:
        raise EmptyInputError(f"{map_dir}: no pruned_argoverse_<CITY>_<id>_vector_map.xml "
                              "files, expected the Argoverse 1 map_files directory")
    return maps


def _name_csv_column(path: Path, arrow_message: str) -> str:
    # pyarrow names a bad column by number only ("In CSV column #3: ..."): add its name.
    match = re.search(r"column #(\d+)", arrow_message)
    with open(path, encoding="utf-8", errors="replace") as handle:
        header = handle.readline().strip().split(",")
    if match is None or int(match[1]) >= len(header):
        return ""
    return f"column {header[int(match[1])]!r}: "


def read_av1_table(path: Path) -> pa.Table:
    """Read an AV1 scenario CSV, checking columns, types and missing values.

    Args:
        path: The CSV file.

    Returns:
        The table with the :data:`AV1_COLUMNS` columns.

    Raises:
        EmptyInputError: The file holds no rows.
        InputFormatError: The CSV is malformed or truncated.
        MissingColumnError: A required column is absent.
        ColumnTypeError: A value does not convert to its column's type.
        InvalidValueError: A value is missing or NaN.
    """
    where = f"{path}: scenario {path.stem}"
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(use_threads=False),
            convert_options=pacsv.ConvertOptions(column_types=AV1_COLUMNS,
                                                  strings_can_be_null=True),
        )
    except pa.ArrowInvalid as err:
        text = str(err)
        if "Empty CSV file" in text:
            raise EmptyInputError(f"{where}: empty file, expected a header and rows") from err
        if "conversion error" in text:
            raise ColumnTypeError(f"{where}: {_name_csv_column(path, text)}{text}, expected "
                                  "numbers in TIMESTAMP, X and Y") from err
        raise InputFormatError(f"{where}: malformed or truncated CSV ({text})") from err
    except OSError as err:
        raise InputFormatError(f"{where}: cannot read ({err})") from err
    for name in AV1_COLUMNS:
        if name not in table.column_names:
            raise MissingColumnError(f"{where}: missing column {name!r}; the header has "
                                     f"{table.column_names}, expected {list(AV1_COLUMNS)}")
    table = table.select(list(AV1_COLUMNS))
    if table.num_rows == 0:
        raise EmptyInputError(f"{where}: header only, expected one row per track and timestep")
    for name in AV1_COLUMNS:
        col = table.column(name)
        if col.null_count:
            row = int(np.argmax(col.is_null().to_numpy(zero_copy_only=False)))
            track = table.column("TRACK_ID")[row].as_py()
            who = f"track {track} " if track is not None and name != "TRACK_ID" else ""
            raise InvalidValueError(f"{where}: {who}column {name!r} is empty or NaN in data "
                                    f"row {row + 1}, expected a value in every row")
    return table


class Argoverse1Adapter(SourceAdapter):
    """Argoverse 1 forecasting: one scenario per CSV, lanes from the city vector maps.

    Attributes:
        external_refs_pruned: Successor/predecessor references to lanes outside their vector
            map dropped (counted once per city map).
    """

    name = "av1"

    def __init__(self, config: Argoverse1Config) -> None:
        """Set up the adapter.

        Args:
            config: Root directory, optional map directory and settings; checked here.

        Raises:
            InvalidValueError: A setting is out of range.
        """
        check_lane_radius_m(config.lane_radius_m)
        if config.history_steps < 1 or config.future_steps < 1:
            raise InvalidValueError(f"history_steps={config.history_steps}, future_steps="
                                    f"{config.future_steps}, expected both >= 1")
        if config.smooth_steps < 1:
            raise InvalidValueError(f"smooth_steps={config.smooth_steps}, expected >= 1")
        self.cfg = config
        self.external_refs_pruned = 0
        self._files: list[Path] | None = None
        self._map_files: dict[str, Path] | None = None
        self._city_lanes: dict[str, LaneGraph] = {}

    def csv_files(self) -> list[Path]:
        """Scenario CSVs under the root, sorted.

        Raises:
            EmptyInputError: There is none.
        """
        if self._files is None:
            if not self.cfg.root.is_dir():
                raise InputFormatError(f"{self.cfg.root}: not a directory, expected the AV1 "
                                       "forecasting data directory")
            files = sorted(self.cfg.root.rglob("*.csv"))
            if not files:
                raise EmptyInputError(f"{self.cfg.root}: no *.csv files found (searched "
                                      "recursively), expected one AV1 CSV per scenario")
            self._files = files
        return self._files

    def map_files(self) -> dict[str, Path]:
        """City -> vector map; empty without a map directory."""
        if self._map_files is None:
            self._map_files = {} if self.cfg.map_dir is None else \
                find_vector_maps(self.cfg.map_dir)
        return self._map_files

    def input_files(self) -> list[Path]:
        """Every scenario CSV, then the vector maps."""
        return [*self.csv_files(), *self.map_files().values()]

    def input_paths(self) -> dict[str, Path]:
        """The root directory and, where given, the map directory."""
        paths = {"root": self.cfg.root}
        if self.cfg.map_dir is not None:
            paths["map directory"] = self.cfg.map_dir
        return paths

    def input_fingerprints(self) -> dict[str, str]:
        """Relative path -> sha256 (CSVs under their root, maps under ``map/``)."""
        out = {p.relative_to(self.cfg.root).as_posix(): file_sha256(p) for p in self.csv_files()}
        out.update({f"map/{p.name}": file_sha256(p) for p in self.map_files().values()})
        return out

    def config(self) -> dict[str, Any]:
        """Settings that change the output (paths do not; map contents are inputs)."""
        return {"lane_radius_m": self.cfg.lane_radius_m,
                "history_steps": self.cfg.history_steps,
                "future_steps": self.cfg.future_steps,
                "smooth_steps": self.cfg.smooth_steps,
                "min_speed_mps": self.cfg.min_speed_mps,
                # since 2026-12-24: step i is the i-th distinct timestamp, kinematics causal
                "steps": "distinct timestamps", "kinematics": "trailing",
                "with_map": self.cfg.map_dir is not None}

    def expected_count(self) -> int:
        """Number of CSV files."""
        return len(self.csv_files())

    def _lanes(self, city: str, center_xy_m: np.ndarray, where: str) -> LaneMap:
        if self.cfg.map_dir is None:
            return LaneMap.empty()
        if city not in self._city_lanes:
            if city not in self.map_files():
                raise InputFormatError(f"{where}: CITY_NAME {city} has no vector map in "
                                       f"{self.cfg.map_dir}, expected one of "
                                       f"{sorted(self.map_files())}")
            try:
                graph = read_av1_vector_map(self.map_files()[city])
            except InputFormatError as err:
                # Same class, with the scenario that needed the map named in front.
                raise type(err)(f"{where}: its city map is unusable: {err}") from err
            self._city_lanes[city] = graph
            self.external_refs_pruned += graph.external_refs_pruned
            logger.info("av1: %s: %d lanes; dropped %d successor/predecessor reference(s) to "
                        "lanes outside the file", graph.where, graph.num_lanes,
                        graph.external_refs_pruned)
        return self._city_lanes[city].crop(center_xy_m, self.cfg.lane_radius_m)

    def load(self, path: Path) -> Scenario:
        """Read one scenario CSV.

        Args:
            path: The CSV file.

        Returns:
            The validated scenario (id: the file stem).

        Raises:
            InputFormatError: Any of its subclasses, naming the file, scenario and track.
        """
        scenario_id = path.stem
        where = f"{path}: scenario {scenario_id}"
        table = read_av1_table(path)
        hist, fut = self.cfg.history_steps, self.cfg.future_steps
        cities = pc.unique(table.column("CITY_NAME")).to_pylist()
        if len(cities) != 1:
            raise InvalidValueError(f"{where}: CITY_NAME holds {sorted(cities)}, expected one "
                                    "city per scenario")
        track_ids, track_of_row = encode_column(table.column("TRACK_ID").combine_chunks())
        xs = table.column("X").to_numpy()
        ys = table.column("Y").to_numpy()
        times = table.column("TIMESTAMP").to_numpy()
        check_finite({"TIMESTAMP": times, "X": xs, "Y": ys}, track_of_row, track_ids, where,
                     lambda row: f"in data row {row + 1}")
        step_of_row = steps_of_timestamps(times, where)
        num_steps = num_steps_of(step_of_row, track_of_row, track_ids, where)
        if num_steps < hist + fut:
            raise TrackTooShortError(f"{where}: {num_steps} distinct timestamps, expected at "
                                     f"least M + T = {hist + fut}")
        valid, pivoted = pivot_rows(track_of_row, step_of_row, track_ids, num_steps,
                                    {"xy": (np.stack([xs, ys], axis=1), np.float64)}, where,
                                    cell_name="10 Hz step")
        xy = pivoted["xy"]

        type_names, type_of_row = encode_column(table.column("OBJECT_TYPE").combine_chunks())
        type_of_track = track_codes(type_of_row, track_of_row, type_names, track_ids,
                                    "OBJECT_TYPE", where, AV1_OBJECT_TYPES)
        focal_code = type_names.index(AV1_FOCAL_TYPE) if AV1_FOCAL_TYPE in type_names else -1
        focal_tracks = np.flatnonzero(type_of_track == focal_code)
        if len(focal_tracks) == 0:
            raise DanglingReferenceError(f"{where}: no track has OBJECT_TYPE AGENT, expected "
                                         "exactly one focal track")
        if len(focal_tracks) > 1:
            raise DuplicateIdError(f"{where}: tracks {[track_ids[i] for i in focal_tracks]} all "
                                   "have OBJECT_TYPE AGENT, expected exactly one")
        focal = int(focal_tracks[0])
        check_focal_window(valid, focal, track_ids[focal], hist, fut, where,
                           focal_name="focal (AGENT) track")
        velocity, heading = kinematics_from_positions(
            xy, valid, 1.0 / AV1_SAMPLE_RATE_HZ, self.cfg.smooth_steps, self.cfg.min_speed_mps)
        city = str(cities[0])
        return Scenario(
            scenario_id=scenario_id,
            dataset="av1",
            source_file=str(Path(path).resolve()),
            source_ids={"scenario_id": scenario_id, "city": city},
            sample_rate_hz=AV1_SAMPLE_RATE_HZ,
            history_steps=hist,
            future_steps=fut,
            track_ids=track_ids,
            object_types=[AV1_OBJECT_TYPES[type_names[c]] for c in type_of_track.tolist()],
            xy_m=xy,
            heading_rad=heading.astype(np.float32),
            velocity_mps=velocity.astype(np.float32),
            valid=valid,
            focal_index=focal,
            lanes=self._lanes(city, xy[focal, hist - 1], where),
        )

    def scenarios(self) -> Iterator[Scenario]:
        """Yield one scenario per CSV, in path order.

        Raises:
            InputFormatError: Any of its subclasses on the first bad file.
        """
        if self.cfg.map_dir is None:
            logger.warning("av1: no map directory given: every scenario will have no lanes "
                           "(pass --map-dir with the pruned_argoverse_*_vector_map.xml files)")
        for path in self.csv_files():
            yield self.load(path)
