"""Predictions made outside this package, imported as an ensemble member.

``teachers predictions import`` reads one file of forecasts and writes a member directory
``PRED/<member_id>/`` that the cluster stage takes exactly like a trained member's (see
:mod:`teachers.data.formats.predictions_arrow`): prediction shard ``NNNNN`` holds the scenarios
of scenario shard ``NNNNN`` in the same order, trajectories in each scenario's focal frame,
plus a ``manifest.json``. Two layouts are read (one Parquet file, any writer: pyarrow, polars,
pandas):

Argoverse 2 submission (``av2``), the layout the devkit's ``ChallengeSubmission`` writes, one
row per (scenario, track, mode), world frame::

    scenario_id             string
    track_id                string          the scenario's focal track
    probability             floating        the K probabilities of a scenario sum to 1
    predicted_trajectory_x  list<floating>  T positions, metres, world (map) frame
    predicted_trajectory_y  list<floating>

Plain (``plain``), one row per (scenario, mode), any frame::

    scenario_id   string
    mode          integer (optional)  0 .. K-1; without it, the row order of a scenario
    probability   floating            the K probabilities of a scenario sum to 1
    trajectory_x  list<floating>      T positions, metres
    trajectory_y  list<floating>
    frame         string              "world": the scenario shards' source frame;
                                      "focal": the focal agent frame of the reference window
                                      (origin at the focal agent's position at the last
                                      history step, x along its heading there)
    track_id      string (optional)   checked to be the focal track where present

Rows may come in any order; each scenario must have the same K, modes 0 .. K-1 once each.
Everything is checked against the scenario shards before anything is written, with named
errors: :class:`~teachers.errors.UnknownScenarioError` (an id the shards lack),
:class:`~teachers.errors.HorizonMismatchError` (a trajectory of another T than the
scenarios'), :class:`~teachers.errors.ProbabilitySumError`,
:class:`~teachers.errors.InvalidValueError` (NaN/inf, negative probabilities, an unknown
frame, a track that is not the focal one), :class:`~teachers.errors.MissingColumnError` and
:class:`~teachers.errors.ColumnTypeError`. A scenario of the shards with no prediction is a
:class:`~teachers.errors.PredictionShardError` unless ``allow_missing`` (the cluster stage then
needs ``--allow-missing-members``).

The member's manifest is keyed by the file's and the scenario shards' sha256 and the import
settings, so a re-run is a no-op and another file is refused unless ``overwrite``; it records
``num_modes`` (K), ``future_steps`` (T) and ``sample_rate_hz``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from teachers.data.formats.predictions import SCORE_SUM_ATOL, Predictions, first_unnormalised
from teachers.data.formats.predictions_arrow import PREDICTIONS_VERSION, write_prediction_shard
from teachers.data.formats.scenario import Scenario
from teachers.data.formats.scenario_arrow import table_to_scenarios
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    ShardSetWriter,
    file_sha256,
    read_manifest,
    read_shard_table,
    shard_paths,
)
from teachers.data.view.features import to_frame
from teachers.errors import (
    ColumnTypeError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    PredictionShardError,
    ProbabilitySumError,
    UnknownScenarioError,
)

#: The Argoverse 2 submission layout (``av2.datasets.motion_forecasting.eval.submission``).
AV2_SUBMISSION_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("probability", pa.float64(), nullable=False),
        pa.field("predicted_trajectory_x", pa.list_(pa.float64()), nullable=False),
        pa.field("predicted_trajectory_y", pa.list_(pa.float64()), nullable=False),
    ]
)
FRAMES = ("world", "focal")


class ImportFormat(enum.Enum):
    """Layouts :func:`import_predictions` reads (see the module docstring)."""

    AV2 = "av2"
    PLAIN = "plain"


#: Format -> (scenario, probability, x, y) column names.
_COLUMNS = {
    ImportFormat.AV2: ("scenario_id", "probability", "predicted_trajectory_x",
                       "predicted_trajectory_y"),
    ImportFormat.PLAIN: ("scenario_id", "probability", "trajectory_x", "trajectory_y"),
}


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote.

    Attributes:
        member_dir: ``PRED/<member_id>``.
        member_id: The member.
        num_scenarios: Scenarios with predictions.
        num_modes: K.
        future_steps: T.
        num_missing: Scenarios of the shards without a prediction (``allow_missing``).
        written: Whether this run wrote the set (False: it was there already).
    """

    member_dir: Path
    member_id: str
    num_scenarios: int
    num_modes: int
    future_steps: int
    num_missing: int
    written: bool


@dataclass(frozen=True)
class ScenarioFrame:
    """What an import needs of one scenario.

    Attributes:
        shard: The scenario shard's file name.
        focal_track_id: The focal track.
        origin_xy_m: ``[2]`` focal frame origin in the source frame.
        rotation_rad: The focal frame's rotation.
        future_steps: T of the scenario.
        sample_rate_hz: Its sample rate.
    """

    shard: str
    focal_track_id: str
    origin_xy_m: np.ndarray
    rotation_rad: float
    future_steps: int
    sample_rate_hz: float


def reference_frame(scenario: Scenario) -> tuple[np.ndarray, float]:
    """The focal frame of the reference window: ``[2]`` origin (float64) and rotation.

    The same numbers :func:`~teachers.data.view.features.scenario_features` returns as
    ``origin_xy_m`` and ``rotation_rad``: the focal agent's position and heading at the last
    history step.
    """
    e = scenario.history_steps - 1
    f = scenario.focal_index
    return scenario.xy_m[f, e].astype(np.float64), float(scenario.heading_rad[f, e])


def scenario_frames(shards: Path) -> tuple[dict[str, list[str]], dict[str, ScenarioFrame],
                                           dict[str, Any]]:
    """Every scenario of a shard set: shard name -> ids in order, id -> frame, the manifest.

    Raises:
        InputFormatError: Not a finished scenario shard set directory.
    """
    if not shards.is_dir():
        raise InputFormatError(f"{shards}: expected a scenario shard set directory with a "
                               f"{MANIFEST_NAME}")
    paths = shard_paths(shards)
    manifest = read_manifest(shards)
    assert manifest is not None
    order: dict[str, list[str]] = {}
    frames: dict[str, ScenarioFrame] = {}
    for path in paths:
        ids = order.setdefault(path.name, [])
        for sc in table_to_scenarios(read_shard_table(path), where=str(path)):
            origin, rotation = reference_frame(sc)
            ids.append(sc.scenario_id)
            frames[sc.scenario_id] = ScenarioFrame(path.name, sc.focal_track_id, origin,
                                                   rotation, sc.future_steps,
                                                   sc.sample_rate_hz)
    return order, frames, manifest


@dataclass(frozen=True)
class _Rows:
    """The rows of an input file, as arrays (``R`` rows, ``T`` steps)."""

    scenario_ids: list[str]
    track_ids: list[str] | None
    modes: np.ndarray | None
    probs: np.ndarray
    xy_m: np.ndarray
    frames: list[str]


def _column(table: pa.Table, name: str, path: Path, kind: str,
            is_type: Any) -> pa.Array:
    if name not in table.column_names:
        raise MissingColumnError(f"{path}: missing column {name!r} ({kind}); the file has "
                                 f"{table.column_names}")
    col = table.column(name).combine_chunks()
    if pa.types.is_dictionary(col.type):
        col = col.dictionary_decode()
    if not is_type(col.type):
        raise ColumnTypeError(f"{path}: column {name!r} has type {col.type}, expected {kind}")
    if col.null_count:
        row = int(np.argmax(col.is_null().to_numpy(zero_copy_only=False)))
        raise InvalidValueError(f"{path}: column {name!r} is null at row {row}, expected "
                                "no nulls")
    return col


def _is_string(dtype: pa.DataType) -> bool:
    return bool(pa.types.is_string(dtype) or pa.types.is_large_string(dtype))


def _is_list_of_float(dtype: pa.DataType) -> bool:
    return bool((pa.types.is_list(dtype) or pa.types.is_large_list(dtype)
                 or pa.types.is_fixed_size_list(dtype))
                and (pa.types.is_floating(dtype.value_type)
                     or pa.types.is_integer(dtype.value_type)))


def read_rows(path: Path, fmt: ImportFormat, future_steps: int | None = None) -> _Rows:
    """Read and check the columns of an input file (no scenario shards needed yet).

    Args:
        path: The Parquet file.
        fmt: Its layout.
        future_steps: T every trajectory must have (None: whatever the first row has, and
            the same for all rows).

    Raises:
        MissingColumnError, ColumnTypeError, InvalidValueError, HorizonMismatchError: See
            the module docstring; messages name the file, row and scenario.
    """
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: not a readable Parquet file ({err})") from err
    sid_name, prob_name, x_name, y_name = _COLUMNS[fmt]
    sids = _column(table, sid_name, path, "string", _is_string).to_pylist()
    probs = _column(table, prob_name, path, "floating point",
                    pa.types.is_floating).to_numpy(zero_copy_only=False).astype(np.float64)
    coords = []
    steps = future_steps
    for name in (x_name, y_name):
        lists = _column(table, name, path, "a list of floats", _is_list_of_float)
        lengths = pc.list_value_length(lists).to_numpy(zero_copy_only=False)
        if steps is None:
            steps = int(lengths[0]) if len(lengths) else 0
        wrong = lengths != steps
        if wrong.any():
            row = int(np.argmax(wrong))
            raise HorizonMismatchError(f"{path}: row {row} (scenario {sids[row]}) has "
                                       f"{int(lengths[row])} steps in {name!r}, expected "
                                       f"T={steps}")
        values = pc.list_flatten(lists).to_numpy(zero_copy_only=False).astype(np.float64)
        coords.append(values.reshape(len(lengths), steps or 0))
    xy = np.stack(coords, axis=-1)
    bad = ~np.isfinite(xy).all(axis=(1, 2))
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) trajectory holds "
                                "NaN or inf, expected finite metres")
    bad = ~np.isfinite(probs) | (probs < 0)
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) has probability "
                                f"{probs[row]}, expected a finite number >= 0")
    tracks: list[str] | None = None
    modes = None
    if fmt is ImportFormat.AV2:
        tracks = _column(table, "track_id", path, "string", _is_string).to_pylist()
        frames = ["world"] * len(sids)
    else:
        if "track_id" in table.column_names:
            tracks = _column(table, "track_id", path, "string", _is_string).to_pylist()
        if "mode" in table.column_names:
            modes = _column(table, "mode", path, "integer", pa.types.is_integer).to_numpy(
                zero_copy_only=False).astype(np.int64)
        frames = _column(table, "frame", path, "string", _is_string).to_pylist()
        unknown = [i for i, f in enumerate(frames) if f not in FRAMES]
        if unknown:
            row = unknown[0]
            raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) has frame "
                                    f"{frames[row]!r}, expected one of {list(FRAMES)}")
    return _Rows(sids, tracks, modes, probs, xy, frames)


def _group(rows: _Rows, path: Path) -> tuple[list[str], np.ndarray, int]:
    """Scenario ids in first-seen order, ``[S, K]`` row indices by mode, and K.

    Raises:
        InvalidValueError: Scenarios with different K, or modes not 0 .. K-1 once each.
    """
    ids = rows.scenario_ids
    first: dict[str, int] = {}
    group = np.asarray([first.setdefault(sid, len(first)) for sid in ids], np.int64)
    counts = np.bincount(group, minlength=len(first))
    order = list(first)
    k = int(counts[0]) if len(counts) else 0
    if np.any(counts != k):
        i = int(np.flatnonzero(counts != k)[0])
        raise InvalidValueError(f"{path}: scenario {order[i]} has {int(counts[i])} modes, "
                                f"scenario {order[0]} has {k}; expected the same K for all")
    rank = np.zeros(len(ids), np.int64)
    if rows.modes is None:
        seen = np.zeros(len(order), np.int64)
        for row, g in enumerate(group):
            rank[row] = seen[g]
            seen[g] += 1
    else:
        rank = rows.modes
        bad = (rank < 0) | (rank >= k)
        if bad.any():
            row = int(np.argmax(bad))
            raise InvalidValueError(f"{path}: row {row} (scenario {ids[row]}) has mode "
                                    f"{int(rank[row])}, expected 0 .. {k - 1}")
    index = np.full((len(order), k), -1, np.int64)
    index[group, rank] = np.arange(len(ids))
    if (index < 0).any():
        i = int(np.flatnonzero((index < 0).any(axis=1))[0])
        raise InvalidValueError(f"{path}: scenario {order[i]} has a mode twice, expected modes "
                                f"0 .. {k - 1} once each")
    return order, index, k


def import_predictions(path: Path, fmt: ImportFormat, shards: Path, out_dir: Path,
                       member_id: str, allow_missing: bool = False, overwrite: bool = False,
                       ) -> ImportSummary:
    """Import a file of forecasts as member ``member_id`` under ``out_dir``.

    Args:
        path: An AV2 submission or plain-layout Parquet file.
        fmt: Its layout.
        shards: The scenario shard set the forecasts are for.
        out_dir: ``PRED``; the member goes to ``PRED/<member_id>``.
        member_id: The member's id (a directory name).
        allow_missing: Accept scenarios of the shards without a forecast.
        overwrite: Replace a member set made from another file or shard set.

    Returns:
        What was written.

    Raises:
        UnknownScenarioError, HorizonMismatchError, ProbabilitySumError, InvalidValueError,
        MissingColumnError, ColumnTypeError, PredictionShardError, StaleShardsError: See the
            module docstring.
    """
    if not member_id or Path(member_id).name != member_id or member_id.startswith("."):
        raise InvalidValueError(f"member id {member_id!r}: expected a plain directory name")
    order, frames, manifest = scenario_frames(shards)
    steps = {f.future_steps for f in frames.values()}
    if len(steps) > 1:
        raise HorizonMismatchError(f"{shards}: scenarios of several horizons T={sorted(steps)}, "
                                   "expected one")
    future_steps = steps.pop() if steps else 0
    rows = read_rows(path, fmt, future_steps)
    ids, index, k = _group(rows, path)
    unknown = [sid for sid in ids if sid not in frames]
    if unknown:
        raise UnknownScenarioError(f"{path}: {len(unknown)} scenario id(s) not in {shards}, "
                                   f"e.g. {unknown[:3]}")
    probs = rows.probs[index]
    off = first_unnormalised(probs)
    if off is not None:
        raise ProbabilitySumError(f"{path}: probabilities of scenario {ids[off[0]]} sum to "
                                  f"{off[1]:.6f}, expected 1 (within {SCORE_SUM_ATOL})")
    if rows.track_ids is not None:
        for row, (sid, track) in enumerate(zip(rows.scenario_ids, rows.track_ids,
                                               strict=True)):
            if track != frames[sid].focal_track_id:
                raise InvalidValueError(f"{path}: row {row} predicts track {track} of scenario "
                                        f"{sid}, expected its focal track "
                                        f"{frames[sid].focal_track_id}")
    position = {sid: i for i, sid in enumerate(ids)}
    missing = [sid for sid in frames if sid not in position]
    if missing and not allow_missing:
        raise PredictionShardError(f"{path}: no forecast for {len(missing)} scenario(s) of "
                                   f"{shards}, e.g. {missing[:3]}; pass --allow-missing to "
                                   "import the others (and cluster with "
                                   "--allow-missing-members)")
    rates = {frames[sid].sample_rate_hz for sid in ids}
    spec = ShardSetSpec(
        "predictions",
        {"member_id": member_id, "source": "import", "format": fmt.value,
         "allow_missing": allow_missing, "predictions_version": PREDICTIONS_VERSION},
        {"file": file_sha256(path),
         **{f"scenarios/{s['name']}": s["sha256"] for s in manifest["shards"]}},
        int(manifest["shard_size"]))
    member_dir = out_dir / member_id
    writer = ShardSetWriter(member_dir, spec, overwrite)
    finished = writer.prepare()
    summary = ImportSummary(member_dir, member_id, len(ids), k, future_steps, len(missing),
                            written=finished is None)
    if finished is not None:
        return summary
    entries = []
    for name, shard_ids in order.items():
        have = [sid for sid in shard_ids if sid in position]
        if writer.missing([name]):
            write_prediction_shard(writer.path(name), _member_shard(rows, index, position,
                                                                    frames, have, member_id))
        entries.append({"name": name, "num_scenarios": len(have), "num_rows": len(have) * k})
    writer.finish(entries, num_scenarios=len(ids), member_id=member_id, num_modes=k,
                  future_steps=future_steps, predictions_version=PREDICTIONS_VERSION,
                  sample_rate_hz=rates.pop() if len(rates) == 1 else None,
                  imported_format=fmt.value)
    return summary


def _member_shard(rows: _Rows, index: np.ndarray, position: dict[str, int],
                  frames: dict[str, ScenarioFrame], ids: list[str], member_id: str
                  ) -> Predictions:
    """One prediction shard: the forecasts of ``ids``, moved into their focal frames."""
    k = index.shape[1]
    t = rows.xy_m.shape[1]
    xy = np.zeros((len(ids), k, t, 2), np.float32)
    probs = np.zeros((len(ids), k), np.float32)
    origin = np.zeros((len(ids), 2), np.float64)
    rotation = np.zeros(len(ids), np.float64)
    for i, sid in enumerate(ids):
        frame = frames[sid]
        rows_of = index[position[sid]]
        for mode, row in enumerate(rows_of):
            traj = rows.xy_m[row]
            if rows.frames[row] == "world":
                traj = to_frame(traj, frame.origin_xy_m, frame.rotation_rad)
            xy[i, mode] = traj
        probs[i] = rows.probs[rows_of]
        origin[i], rotation[i] = frame.origin_xy_m, frame.rotation_rad
    return Predictions(member_id, ids, xy, probs, origin, rotation)
