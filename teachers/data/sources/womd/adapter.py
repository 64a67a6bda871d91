"""Waymo Open Motion Dataset adapter: scenario TFRecords -> one scenario per track to predict.

Input: ``.tfrecord`` files (the official ``training.tfrecord-00000-of-01000`` names too), one
``waymo.open_dataset.Scenario`` protocol buffer per record, read without TensorFlow: the
framing and both CRCs by :mod:`teachers.data.sources.womd.tfrecord`, the message's fields into a
:class:`~teachers.data.sources.womd.record.WomdRecord` by one of two decoders
(:class:`Decoder`): ``wire`` (the default) decodes the wire format straight into arrays
(:mod:`teachers.data.sources.womd.wire`); ``protobuf`` parses a message with the schema of
:mod:`teachers.data.sources.womd.proto` and copies its fields. Both give equal records, so the
same shards. ``PATH`` is one file or a directory searched recursively for ``*.tfrecord*``.
With ``workers`` > 1, records are decoded and cut into scenarios in parallel processes; the
scenarios come back in file and record order, so the shards do not depend on it.

Windows are the dataset's own: ``history_steps = current_time_index + 1`` (11: 1.1 s) and the
steps after it are the future (80: 8 s at 10 Hz); ``future_steps`` may ask for fewer (the rest
stay as extra ground truth). ``timestamps_seconds`` must be 0.1 s apart (within 5 ms), which
the recorded motion must confirm (:func:`teachers.data.sources.timing.check_time_step`).

Test split. A record of the test split holds the history only (11 steps, the current one last).
It imports as scenarios *without a future*, as the Argoverse 2 test split does: the
``future_steps`` steps after the history are padded as invalid (``valid`` False, values 0) and
``source_ids`` holds ``"has_future": false``
(:data:`~teachers.data.formats.scenario.HAS_FUTURE_KEY`). Every other check is the same. A
record with some future steps, but fewer than ``future_steps``, is refused as before.

Scenarios. Each entry of ``tracks_to_predict`` gives one scenario, id ``<scenario_id>/<track
id>``, whose focal agent is that track (it must be valid at the current step) and whose agents
are all tracks of the record, in record order, every state kept (invalid states are zeros).
Object types map as TYPE_VEHICLE -> vehicle, TYPE_PEDESTRIAN -> pedestrian, TYPE_CYCLIST ->
cyclist, TYPE_OTHER -> unknown; TYPE_UNSET (the proto calls it an error) is refused. Every
state's box ``length`` and ``width`` become the scenario's ``length_m`` / ``width_m`` (0 at
invalid states, as every other value; the overlap rate of :mod:`teachers.metrics.womd` needs
them); a valid state's must be finite metres in [0, 100]
(:data:`~teachers.data.formats.scenario.MAX_BOX_SIZE_M`).

Lanes are the ``lane`` map features (LaneCenter), lane id = feature id: polyline x/y in travel
order, ``exit_lanes`` -> successors, ``entry_lanes`` -> predecessors (references to lanes not in
the record are dropped and counted), and of the ``left_neighbors`` / ``right_neighbors`` (the
schema keeps one per side) the one whose ``self`` segment is longest. A lane of one polyline
point becomes a zero-length two-point lane, a lane of none is dropped (both counted). WOMD has
no intersection attribute (``interpolating`` is false on every lane of the real sample, and its
boundary-less lanes are not the junction ones), so ``is_intersection`` comes from the lane
graph's geometry (:func:`teachers.data.view.lanes.junction_lanes`), as for CommonRoad 2018b. The
graph is built once per record and cropped per focal agent to ``lane_radius_m`` around its
current position. Road lines, road edges, stop signs, crosswalks, speed bumps and driveways
have no place in the shard schema and are counted only.

Dynamic map states (traffic signals) are summarised in ``source_ids``: the number of steps that
carry them and, as ``signals_at_current``, each controlled lane's state at the current step
(``{"<lane id>": "LANE_STATE_GO", ...}``); the per-step history is not kept.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError

from teachers.data.formats.scenario import HAS_FUTURE_KEY, Scenario
from teachers.data.formats.shards import file_sha256
from teachers.data.geometry import vector_length
from teachers.data.sources.base import SourceAdapter, check_lane_radius_m
from teachers.data.sources.timing import check_time_step, implied_time_step_s
from teachers.data.sources.womd.proto import enum_name, scenario_class
from teachers.data.sources.womd.record import (
    LANE_KIND,
    MAP_FEATURE_KINDS,
    WomdRecord,
    record_from_message,
)
from teachers.data.sources.womd.tfrecord import iter_records
from teachers.data.sources.womd.wire import decode_scenario
from teachers.data.view.lanes import LaneGraph, junction_lanes, split_ranges
from teachers.errors import (
    ConfigError,
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    ProtoDecodeError,
    RecordFormatError,
    TeachersError,
    TrackTooShortError,
)

logger = logging.getLogger(__name__)

WOMD_SAMPLE_RATE_HZ = 10.0
WOMD_TIME_STEP_S = 0.1
#: Largest accepted deviation of a timestamp step from 0.1 s (the sample's: 5e-5 s).
WOMD_TIME_STEP_TOLERANCE_S = 0.005
WOMD_HISTORY_STEPS = 11
WOMD_FUTURE_STEPS = 80

#: ``Track.ObjectType`` number -> :data:`teachers.data.formats.scenario.OBJECT_TYPES` (0, unset,
#: refused).
WOMD_OBJECT_TYPES: dict[int, str] = {1: "vehicle", 2: "pedestrian", 3: "cyclist", 4: "unknown"}


class Decoder(enum.Enum):
    """How a record's bytes become a :class:`~teachers.data.sources.womd.record.WomdRecord`.

    ``wire``: the wire format straight into arrays (:mod:`teachers.data.sources.womd.wire`);
    ``protobuf``: protobuf's parser, then the message's fields copied (the reference).
    """

    WIRE = "wire"
    PROTOBUF = "protobuf"


@dataclass(frozen=True)
class WomdConfig:
    """Settings of the WOMD import.

    Attributes:
        root: A TFRecord file, or a directory searched recursively for ``*.tfrecord*``.
        lane_radius_m: Keep lanes whose centerline passes within this distance of the focal
            agent's current position, metres, > 0.
        future_steps: T, steps to predict, 1 .. the record's steps after the current one (80).
        decoder: How records are decoded; both give the same shards, so it is not part of the
            shard set's config.
    """

    root: Path
    lane_radius_m: float = 100.0
    future_steps: int = WOMD_FUTURE_STEPS
    decoder: Decoder = Decoder.WIRE


@dataclass
class WomdStats:
    """What an import read and kept, summed over records.

    Attributes:
        records: Scenario records read.
        scenarios: Scenarios written (one per track to predict).
        tracks: Tracks of the records.
        valid_states: Valid object states of the records.
        lanes: Lane map features of the records (all in the graphs, before cropping).
        single_point_lanes: Lanes of one polyline point, kept as zero-length lanes.
        empty_lanes: Lanes without polyline points, dropped.
        external_refs_pruned: Entry/exit/neighbour references to lanes not in their record.
        other_map_features: Map features that are not lanes, by kind (road_line, ...).
    """

    records: int = 0
    scenarios: int = 0
    tracks: int = 0
    valid_states: int = 0
    lanes: int = 0
    single_point_lanes: int = 0
    empty_lanes: int = 0
    external_refs_pruned: int = 0
    other_map_features: dict[str, int] = field(default_factory=dict)

    def add(self, other: WomdStats) -> None:
        """Add the counts of ``other`` to these."""
        for spec in fields(self):
            if spec.name != "other_map_features":
                setattr(self, spec.name, getattr(self, spec.name) + getattr(other, spec.name))
        for name, count in other.other_map_features.items():
            self.other_map_features[name] = self.other_map_features.get(name, 0) + count


def find_tfrecords(root: Path) -> list[Path]:
    """The TFRecord files of an import: ``root`` itself, or ``*.tfrecord*`` below it, sorted.

    Raises:
        InputFormatError: ``root`` does not exist.
        EmptyInputError: A directory holds no ``*.tfrecord*`` file, or a file is of 0 bytes.
    """
    if root.is_file():
        files = [root]
    elif not root.is_dir():
        raise InputFormatError(f"{root}: no such file or directory, expected a WOMD scenario "
                               "TFRecord file or a directory of them")
    else:
        files = sorted(p for p in root.rglob("*.tfrecord*") if p.is_file())
    if not files:
        raise EmptyInputError(f"{root}: no *.tfrecord* files found (searched recursively), "
                              "expected WOMD scenario TFRecords such as "
                              "training.tfrecord-00000-of-01000")
    # Any other byte count frames a record or fails the framing checks with a named error.
    empty = [p for p in files if p.stat().st_size == 0]
    if empty:
        raise EmptyInputError(f"{empty[0]}: 0 bytes, no record, expected WOMD Scenario "
                              "records (a file cut short or never written?)")
    return files


def read_scenario_protos(path: Path) -> Iterator[tuple[int, Any]]:
    """Yield ``(record index, Scenario message)`` for every record of a TFRecord file.

    Raises:
        RecordFormatError: A record is truncated or fails a checksum.
        ProtoDecodeError: A record's bytes are not a Scenario protocol buffer.
    """
    scenario_type = scenario_class()
    for index, data in enumerate(iter_records(path)):
        try:
            message = scenario_type.FromString(data)
        except (DecodeError, RuntimeError, ValueError, TypeError, IndexError) as err:
            # The pure-Python parser can fail with any of these on garbage bytes.
            raise ProtoDecodeError(f"{path}: record {index}: {len(data)} bytes that are not a "
                                   f"waymo.open_dataset.Scenario message ({err})") from err
        yield index, message


def decode_record(data: bytes, path: Path, index: int, decoder: Decoder) -> WomdRecord:
    """The :class:`WomdRecord` of one record's bytes.

    Args:
        data: The record's bytes.
        path: Its file, for messages.
        index: Its record index in the file, for messages.
        decoder: Which decoder reads it.

    Raises:
        ProtoDecodeError: The bytes are not a Scenario protocol buffer; names file and record.
    """
    try:
        if decoder is Decoder.WIRE:
            return decode_scenario(data)
        return record_from_message(scenario_class().FromString(data))
    except (ProtoDecodeError, DecodeError, RuntimeError, ValueError, TypeError,
            IndexError) as err:
        # The pure-Python parser can fail with any of these on garbage bytes.
        raise ProtoDecodeError(f"{path}: record {index}: {len(data)} bytes that are not a "
                               f"waymo.open_dataset.Scenario message ({err})") from err


def _neighbor_id(rows: np.ndarray, known: set[int]) -> tuple[int, int]:
    # (chosen lane id or -1, references to lanes not in the record); longest self segment wins.
    best, best_len, missing = -1, -1, 0
    for feature_id, self_start, self_end in rows.tolist():
        if feature_id not in known:
            missing += 1
            continue
        length = self_end - self_start
        if length > best_len:
            best, best_len = feature_id, length
    return best, missing


def _split(flat: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """``flat`` cut into consecutive pieces of ``counts`` (views)."""
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return split_ranges(flat, offsets)


def womd_lane_graph(record: WomdRecord, where: str, stats: WomdStats | None = None) -> LaneGraph:
    """Lane graph of every ``lane`` map feature of a Scenario record (see module docstring).

    Args:
        record: The record's fields.
        where: File, record and scenario, for messages.
        stats: Counts to add to (lanes, padded and dropped lanes, pruned references).

    Returns:
        The graph; ``external_refs_pruned`` counts entry, exit and neighbour references to lanes
        that are not in the record.

    Raises:
        DuplicateIdError: Two lanes share a feature id.
        InvalidValueError: A polyline holds NaN or inf.
    """
    stats = stats if stats is not None else WomdStats()
    for kind in record.feature_kinds.tolist():
        if kind != LANE_KIND:
            name = MAP_FEATURE_KINDS.get(kind, "unset")
            stats.other_map_features[name] = stats.other_map_features.get(name, 0) + 1
    all_ids = record.lane_ids
    point_counts = record.lane_point_counts
    stats.lanes += len(all_ids)
    bad = ~np.isfinite(record.lane_points_m[:, :2]).all(axis=1)
    if bad.any():
        # Checked before the geometry, which would fail on it without naming the lane.
        first = int(np.argmax(bad))
        lane = int(np.searchsorted(np.cumsum(point_counts), first, side="right"))
        point = first - int(point_counts[:lane].sum())
        raise InvalidValueError(f"{where}: lane {all_ids[lane]} has NaN or inf at polyline "
                                f"point {point}, expected finite metres")
    points = _split(record.lane_points_m[:, :2], point_counts)
    entries = _split(record.lane_entry_ids, record.lane_entry_counts)
    exits = _split(record.lane_exit_ids, record.lane_exit_counts)
    lefts = _split(record.left_neighbors, record.left_neighbor_counts)
    rights = _split(record.right_neighbors, record.right_neighbor_counts)
    kept, lines = [], []
    for lane, line in enumerate(points):
        if len(line) == 0:
            stats.empty_lanes += 1
            logger.debug("%s: lane %d has no polyline point, dropped", where, all_ids[lane])
            continue
        if len(line) == 1:
            stats.single_point_lanes += 1
            line = np.repeat(line, 2, axis=0)
        kept.append(lane)
        lines.append(np.ascontiguousarray(line))
    lane_ids = all_ids[kept].astype(np.int64)
    known = set(lane_ids.tolist())
    successors = [exits[k] for k in kept]
    predecessors = [entries[k] for k in kept]
    left: list[int] = []
    right: list[int] = []
    missing = 0
    for k in kept:
        for rows, out in ((lefts[k], left), (rights[k], right)):
            lane_id, unknown = _neighbor_id(rows, known)
            out.append(lane_id)
            missing += unknown
    neighbors = [np.concatenate([lefts[k][:, 0], rights[k][:, 0]]) for k in kept]

    def flat(arrays: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
        return np.concatenate(arrays) if arrays else empty

    def counts(arrays: list[np.ndarray]) -> np.ndarray:
        return np.array([len(a) for a in arrays], np.int64)

    no_refs = np.zeros(0, np.int64)
    if len(set(lane_ids.tolist())) == len(lane_ids):
        is_intersection = junction_lanes(lane_ids, lines, successors, predecessors, neighbors)
    else:
        is_intersection = np.zeros(len(lane_ids), np.bool_)  # build() names the duplicate
    graph = LaneGraph.build(
        where, lane_ids, flat(lines, np.zeros((0, 2), np.float64)), counts(lines),
        flat(successors, no_refs), counts(successors), flat(predecessors, no_refs),
        counts(predecessors), np.array(left, np.int64), np.array(right, np.int64),
        is_intersection, source_lane_ids=[str(i) for i in lane_ids.tolist()])
    pruned = graph.external_refs_pruned + missing
    stats.external_refs_pruned += pruned
    if pruned:
        logger.debug("%s: dropped %d reference(s) to lanes not in the record", where, pruned)
    return graph


@dataclass(frozen=True)
class WomdTracks:
    """The tracks of one Scenario message as arrays: ``A`` tracks, ``W`` steps.

    Attributes:
        track_ids: ``A`` track ids as text, unique.
        object_types: ``A`` entries of :data:`~teachers.data.formats.scenario.OBJECT_TYPES`.
        xy_m: ``[A, W, 2]`` float64 box centres, metres (zeros where invalid).
        heading_rad: ``[A, W]`` float32.
        velocity_mps: ``[A, W, 2]`` float32.
        valid: ``[A, W]`` bool.
        length_m: ``[A, W]`` float32 box lengths, metres (zeros where invalid).
        width_m: ``[A, W]`` float32 box widths, metres (zeros where invalid).
    """

    track_ids: list[str]
    object_types: list[str]
    xy_m: np.ndarray
    heading_rad: np.ndarray
    velocity_mps: np.ndarray
    valid: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray


def womd_tracks(record: WomdRecord, where: str) -> WomdTracks:
    """Every track of a Scenario record, checked (ids, types, state counts, finite values).

    Raises:
        EmptyInputError: No tracks or no timestamps.
        DuplicateIdError: Two tracks share an id.
        InvalidValueError: An unset or unknown object type, or a NaN/inf in a valid state
            (box sizes included).
        InputFormatError: A track's state count differs from the number of timestamps.
    """
    num_steps = len(record.timestamps_s)
    num_tracks = len(record.track_ids)
    if not num_tracks or not num_steps:
        raise EmptyInputError(f"{where}: {num_tracks} tracks and {num_steps} timestamps, "
                              "expected both > 0")
    track_ids = [str(track_id) for track_id in record.track_ids.tolist()]
    if len(set(track_ids)) != len(track_ids):
        dup = next(t for t in track_ids if track_ids.count(t) > 1)
        raise DuplicateIdError(f"{where}: track id {dup} occurs twice, expected unique ids")
    object_types = []
    for track_id, object_type, count in zip(track_ids, record.object_types.tolist(),
                                            record.state_counts.tolist(), strict=True):
        if object_type not in WOMD_OBJECT_TYPES:
            name = enum_name("Track", "ObjectType", object_type)
            raise InvalidValueError(f"{where}: track {track_id} has object_type {name}, "
                                    "expected one of TYPE_VEHICLE, TYPE_PEDESTRIAN, "
                                    "TYPE_CYCLIST, TYPE_OTHER")
        if count != num_steps:
            raise InputFormatError(f"{where}: track {track_id} has {count} states, "
                                   f"expected one per timestamp ({num_steps})")
        object_types.append(WOMD_OBJECT_TYPES[object_type])
    values = np.stack([record.center_x_m, record.center_y_m, record.heading_rad,
                       record.velocity_x_mps, record.velocity_y_mps, record.length_m,
                       record.width_m],
                      axis=-1).astype(np.float64).reshape(num_tracks, num_steps, 7)
    valid = record.valid.reshape(num_tracks, num_steps)
    values[~valid] = 0.0
    bad = ~np.isfinite(values).all(axis=-1)
    if bad.any():
        track, step = (int(v) for v in np.argwhere(bad)[0])
        raise InvalidValueError(f"{where}: track {track_ids[track]} has NaN or inf in its state "
                                f"at step {step}, expected finite values")
    return WomdTracks(track_ids=track_ids, object_types=object_types,
                      xy_m=values[..., :2].copy(), heading_rad=values[..., 2].astype(np.float32),
                      velocity_mps=values[..., 3:5].astype(np.float32), valid=valid,
                      length_m=values[..., 5].astype(np.float32),
                      width_m=values[..., 6].astype(np.float32))


def _check_timestamps(timestamps_s: np.ndarray, where: str) -> None:
    # A NaN step passes the spacing test below (a comparison with NaN is False): refuse it first.
    bad = ~np.isfinite(timestamps_s)
    if bad.any():
        first = int(np.argmax(bad))
        raise InvalidValueError(f"{where}: timestamps_seconds[{first}] is "
                                f"{timestamps_s[first]}, expected finite seconds "
                                f"{WOMD_TIME_STEP_S} s apart")
    steps = np.diff(timestamps_s)
    off = np.abs(steps - WOMD_TIME_STEP_S) > WOMD_TIME_STEP_TOLERANCE_S
    if off.any():
        first = int(np.argmax(off))
        raise InvalidValueError(f"{where}: timestamps_seconds[{first}..{first + 1}] are "
                                f"{steps[first]:.6g} s apart, expected {WOMD_TIME_STEP_S} s "
                                f"(10 Hz) within {WOMD_TIME_STEP_TOLERANCE_S} s")


def _pad_steps(tracks: WomdTracks, num_steps: int) -> WomdTracks:
    """``tracks`` padded with invalid zero states up to ``num_steps`` steps (the test split)."""
    pad = num_steps - tracks.valid.shape[1]
    return WomdTracks(
        track_ids=tracks.track_ids, object_types=tracks.object_types,
        xy_m=np.pad(tracks.xy_m, ((0, 0), (0, pad), (0, 0))),
        heading_rad=np.pad(tracks.heading_rad, ((0, 0), (0, pad))),
        velocity_mps=np.pad(tracks.velocity_mps, ((0, 0), (0, pad), (0, 0))),
        valid=np.pad(tracks.valid, ((0, 0), (0, pad))),
        length_m=np.pad(tracks.length_m, ((0, 0), (0, pad))),
        width_m=np.pad(tracks.width_m, ((0, 0), (0, pad))))


def _signals_at(record: WomdRecord, step: int) -> dict[str, str]:
    if step >= len(record.signal_counts):
        return {}
    first = int(record.signal_counts[:step].sum())
    stop = first + int(record.signal_counts[step])
    return {str(lane): enum_name("TrafficSignalLaneState", "State", state)
            for lane, state in zip(record.signal_lane_ids[first:stop].tolist(),
                                   record.signal_states[first:stop].tolist(), strict=True)}


def womd_scenarios(record: WomdRecord, path: Path, record_index: int, config: WomdConfig,
                   stats: WomdStats | None = None) -> list[Scenario]:
    """The scenarios of one Scenario record: one per track to predict.

    Args:
        record: The record's fields (:func:`decode_record`).
        path: Its TFRecord file (stored as the scenarios' source file).
        record_index: Its record in the file.
        config: Future steps and lane radius.
        stats: Counts to add to.

    Returns:
        Validated scenarios, in ``tracks_to_predict`` order.

    Raises:
        InputFormatError: Any of its subclasses, naming file, record, scenario and track.
    """
    stats = stats if stats is not None else WomdStats()
    scenario_id = record.scenario_id
    where = f"{path}: record {record_index}: scenario {scenario_id or '<no id>'}"
    if not scenario_id:
        raise InputFormatError(f"{where}: the Scenario has no scenario_id, expected one")
    tracks = womd_tracks(record, where)
    num_tracks, num_steps = tracks.valid.shape
    current = record.current_time_index
    if not 1 <= current < num_steps:
        raise InvalidValueError(f"{where}: current_time_index {current}, expected in [1, "
                                f"{num_steps - 1}] for {num_steps} timestamps")
    history, future = current + 1, config.future_steps
    # The test split holds the history only: no future to check, padded below.
    with_future = num_steps > history
    if with_future and num_steps - history < future:
        raise TrackTooShortError(f"{where}: {num_steps - history} steps after the current one "
                                 f"(index {current}), expected at least future_steps = {future}")
    _check_timestamps(record.timestamps_s, where)
    speed = vector_length(tracks.velocity_mps)
    check_time_step(WOMD_TIME_STEP_S, implied_time_step_s(tracks.xy_m, tracks.valid, speed),
                    f"{where}: timestamps_seconds")
    if not len(record.predict_track_index):
        logger.debug("%s: no tracks_to_predict, no scenario", where)
    graph = womd_lane_graph(record, where, stats)
    if not with_future:
        tracks = _pad_steps(tracks, history + future)
    sdc = record.sdc_track_index
    common = {
        "scenario_id": scenario_id,
        "record_index": record_index,
        "current_time_index": current,
        "sdc_track_id": tracks.track_ids[sdc] if 0 <= sdc < num_tracks else None,
        "objects_of_interest": record.objects_of_interest.tolist(),
        "num_dynamic_map_states": len(record.signal_counts),
        "signals_at_current": _signals_at(record, current),
        **({} if with_future else {HAS_FUTURE_KEY: False}),
    }
    scenarios, seen = [], set()
    source_file = str(path.resolve())
    for index, difficulty in zip(record.predict_track_index.tolist(),
                                 record.predict_difficulty.tolist(), strict=True):
        if not 0 <= index < num_tracks:
            raise DanglingReferenceError(f"{where}: tracks_to_predict names track index {index}, "
                                         f"expected one of the {num_tracks} tracks")
        track_id = tracks.track_ids[index]
        if index in seen:
            raise DuplicateIdError(f"{where}: track {track_id} is in tracks_to_predict twice, "
                                   "expected each once")
        seen.add(index)
        if not tracks.valid[index, current]:
            raise TrackTooShortError(f"{where}: track to predict {track_id} is not valid at the "
                                     f"current step {current}, expected a valid state there")
        scenarios.append(Scenario(
            scenario_id=f"{scenario_id}/{track_id}",
            dataset="womd",
            source_file=source_file,
            source_ids={**common, "track_id": track_id, "track_index": index,
                        "difficulty": enum_name("RequiredPrediction", "DifficultyLevel",
                                                difficulty)},
            sample_rate_hz=WOMD_SAMPLE_RATE_HZ,
            history_steps=history,
            future_steps=future,
            track_ids=tracks.track_ids,
            object_types=tracks.object_types,
            xy_m=tracks.xy_m,
            heading_rad=tracks.heading_rad,
            velocity_mps=tracks.velocity_mps,
            valid=tracks.valid,
            focal_index=index,
            lanes=graph.crop(tracks.xy_m[index, current], config.lane_radius_m),
            length_m=tracks.length_m,
            width_m=tracks.width_m,
        ))
    stats.records += 1
    stats.tracks += num_tracks
    stats.valid_states += int(tracks.valid.sum())
    stats.scenarios += len(scenarios)
    return scenarios


def record_scenarios(data: bytes, path: Path, index: int, config: WomdConfig
                     ) -> tuple[list[Scenario], WomdStats] | TeachersError:
    """The scenarios and counts of one record's bytes, or the named error it raised.

    The job a worker runs: errors come back as values, so the parent raises the first bad
    record's error in record order, whatever order the workers finish in.
    """
    stats = WomdStats()
    try:
        record = decode_record(data, path, index, config.decoder)
        return womd_scenarios(record, path, index, config, stats), stats
    except TeachersError as err:
        return err


def _given(error: TeachersError) -> TeachersError:
    return error


class WomdAdapter(SourceAdapter):
    """Waymo Open Motion Dataset: one scenario per track to predict of every record.

    Attributes:
        workers: Processes decoding records in parallel (joblib); the output does not depend
            on it.
        stats: What the import read so far (see :class:`WomdStats`).
    """

    name = "womd"

    def __init__(self, config: WomdConfig, workers: int = 1) -> None:
        """Set up the adapter.

        Args:
            config: Input path and settings; checked here.
            workers: Parallel processes, >= 1.

        Raises:
            InvalidValueError: A setting is out of range.
            ConfigError: ``workers`` < 1.
        """
        check_lane_radius_m(config.lane_radius_m)
        if isinstance(config.future_steps, bool) or config.future_steps < 1:
            raise InvalidValueError(f"future_steps={config.future_steps}, expected >= 1")
        if isinstance(workers, bool) or workers < 1:
            raise ConfigError(f"womd import: workers={workers}, expected an int >= 1")
        self.cfg = config
        self.workers = workers
        self.stats = WomdStats()
        self._files: list[Path] | None = None

    def input_files(self) -> list[Path]:
        """The TFRecord files, sorted (see :func:`find_tfrecords`)."""
        if self._files is None:
            self._files = find_tfrecords(self.cfg.root)
        return self._files

    def input_paths(self) -> dict[str, Path]:
        """The TFRecord file or directory given."""
        return {"input": self.cfg.root}

    def input_fingerprints(self) -> dict[str, str]:
        """Path relative to the root (the file name for a file root) -> sha256."""
        root = self.cfg.root
        return {(p.name if root.is_file() else p.relative_to(root).as_posix()): file_sha256(p)
                for p in self.input_files()}

    def config(self) -> dict[str, Any]:
        """Settings that change the output (the root path does not).

        ``box_sizes`` marks sets that hold the states' box sizes, so a set imported before
        they were kept is stale, not silently reused without them.
        """
        return {"lane_radius_m": self.cfg.lane_radius_m, "future_steps": self.cfg.future_steps,
                "box_sizes": True}

    def scenarios(self) -> Iterator[Scenario]:
        """Yield the scenarios of every record of every file, in file and record order.

        Raises:
            EmptyInputError: A file of 0 bytes (see :func:`find_tfrecords`).
            InputFormatError: Any of its subclasses on the first bad record.
        """
        results = self._serial() if self.workers == 1 else self._parallel()
        for result in results:
            if isinstance(result, TeachersError):
                raise result
            scenarios, stats = result
            self.stats.add(stats)
            yield from scenarios
        if self.stats.records and not self.stats.scenarios:
            logger.warning("womd: %d record(s) without any track to predict",
                           self.stats.records)
        logger.info("womd: %d scenario(s) from %d record(s); %d lane(s), %d reference(s) to "
                    "lanes outside their record dropped", self.stats.scenarios,
                    self.stats.records, self.stats.lanes, self.stats.external_refs_pruned)

    def _serial(self) -> Iterator[tuple[list[Scenario], WomdStats] | TeachersError]:
        for path in self.input_files():
            for index, data in enumerate(iter_records(path)):
                yield record_scenarios(data, path, index, self.cfg)

    def _parallel(self) -> Iterator[tuple[list[Scenario], WomdStats] | TeachersError]:
        from joblib import Parallel, delayed

        def jobs() -> Iterator[Any]:
            # The parent reads and checks the framing; a bad frame becomes the last job.
            for path in self.input_files():
                try:
                    for index, data in enumerate(iter_records(path)):
                        yield delayed(record_scenarios)(data, path, index, self.cfg)
                except RecordFormatError as err:
                    yield delayed(_given)(err)
                    return

        # Results come back in job order, so the shards equal those of a serial run.
        parallel = Parallel(n_jobs=self.workers, return_as="generator")
        yield from parallel(jobs())
