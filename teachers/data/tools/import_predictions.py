"""Predictions made outside this package, imported as an ensemble member.

``teachers predictions import`` reads one file of forecasts and writes a member directory
``PRED/<member_id>/`` that the cluster stage takes exactly like a trained member's (see
:mod:`teachers.data.formats.predictions_arrow`): prediction shard ``NNNNN`` holds the scenarios
of scenario shard ``NNNNN`` in the same order, trajectories in each scenario's focal frame,
plus a ``manifest.json``. Two layouts are read (one Parquet file, any writer: pyarrow, polars,
pandas):

Argoverse 2 submission (``av2``), the layout the devkit's ``ChallengeSubmission`` writes, one
row per (scenario, track, mode), world frame, read by
:meth:`~teachers.data.formats.av2_submission.Av2Submission.from_parquet` (its module documents
the columns); ``track_id`` must be the scenario's focal track and T the scenarios' T.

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
needs ``--allow-missing-members``); a file of no rows is an
:class:`~teachers.errors.EmptyInputError`, ``allow_missing`` or not (a member of no scenario
would be one that cluster refuses). Positions beyond
:data:`~teachers.data.formats.scenario.MAX_ABS_COORDINATE_M` (1e7 m) are an
:class:`~teachers.errors.InvalidValueError` naming the row, scenario and value. The member
directory must lie outside the file and the scenario shard set
(:class:`~teachers.errors.OutputPathError`).

The member's manifest is keyed by the file's and the scenario shards' sha256 and the import
settings, so a re-run is a no-op and another file is refused unless ``overwrite``; it records
``num_modes`` (K), ``future_steps`` (T) and ``sample_rate_hz``.
"""

from __future__ import annotations

import enum
from collections.abc import Container
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from teachers.data.formats.av2_submission import (
    Av2Submission,
    checked_column,
    is_string_type,
    read_table,
    trajectory_rows,
)
from teachers.data.formats.paths import refuse_overlap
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
    shard_size_of,
)
from teachers.data.view.features import to_frame
from teachers.errors import (
    EmptyInputError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    PredictionShardError,
    ProbabilitySumError,
    UnknownScenarioError,
)

FRAMES = ("world", "focal")


class ImportFormat(enum.Enum):
    """Layouts :func:`import_predictions` reads (see the module docstring)."""

    AV2 = "av2"
    PLAIN = "plain"


#: The plain layout's (scenario, probability, x, y) column names.
_PLAIN_COLUMNS = ("scenario_id", "probability", "trajectory_x", "trajectory_y")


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
    """The rows of a plain-layout file, as arrays (``R`` rows, ``T`` steps)."""

    scenario_ids: list[str]
    track_ids: list[str] | None
    modes: np.ndarray | None
    probs: np.ndarray
    xy_m: np.ndarray
    frames: list[str]


@dataclass(frozen=True)
class _Forecasts:
    """A file's forecasts by scenario: ``S`` scenarios, ``K`` modes, ``T`` steps.

    Attributes:
        scenario_ids: ``S`` scenario ids, in first-seen order.
        track_ids: ``[S, K]`` the track each mode predicts (object), or None where the file
            names none.
        probs: ``[S, K]`` float64.
        xy_m: ``[S, K, T, 2]`` float64, metres.
        world: ``[S, K]`` bool, whether a mode is in the world frame (else the focal frame).
    """

    scenario_ids: list[str]
    track_ids: np.ndarray | None
    probs: np.ndarray
    xy_m: np.ndarray
    world: np.ndarray

    @staticmethod
    def of_submission(sub: Av2Submission) -> _Forecasts:
        """An Argoverse 2 submission's forecasts (world frame)."""
        k = sub.num_modes
        tracks = np.repeat(np.asarray(sub.track_ids, dtype=object)[:, None], k, axis=1)
        return _Forecasts(sub.scenario_ids, tracks, sub.probs, sub.pred_xy_m,
                          np.ones(sub.probs.shape, bool))


def read_plain_rows(path: Path, future_steps: int, table: pa.Table | None = None) -> _Rows:
    """Read and check the columns of a plain-layout file (no scenario shards needed yet).

    Args:
        path: The Parquet file.
        future_steps: T every trajectory must have.
        table: The file's table where it was read already (None: read it here).

    Raises:
        MissingColumnError, ColumnTypeError, InvalidValueError, HorizonMismatchError: See
            the module docstring; messages name the file, row and scenario.
    """
    table = read_table(path) if table is None else table
    sids, probs, xy = trajectory_rows(table, path, _PLAIN_COLUMNS, future_steps)
    tracks: list[str] | None = None
    modes = None
    if "track_id" in table.column_names:
        tracks = checked_column(table, "track_id", path, "string", is_string_type).to_pylist()
    if "mode" in table.column_names:
        modes = checked_column(table, "mode", path, "integer", pa.types.is_integer).to_numpy(
            zero_copy_only=False).astype(np.int64)
    frames = checked_column(table, "frame", path, "string", is_string_type).to_pylist()
    unknown = [i for i, f in enumerate(frames) if f not in FRAMES]
    if unknown:
        row = unknown[0]
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) has frame "
                                f"{frames[row]!r}, expected one of {list(FRAMES)}")
    return _Rows(sids, tracks, modes, probs, xy, frames)


def _group(rows: _Rows, path: Path) -> _Forecasts:
    """The rows by scenario: ids in first-seen order, modes by ``mode`` or row order.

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
    tracks = None if rows.track_ids is None else np.asarray(rows.track_ids, dtype=object)[index]
    return _Forecasts(order, tracks, rows.probs[index], rows.xy_m[index],
                      np.asarray([f == "world" for f in rows.frames], bool)[index])


def refuse_unknown_ids(table: pa.Table, path: Path, known: Container[str], shards: Path,
                       ) -> None:
    """Refuse a forecast file naming a scenario id that the scenario shards do not hold.

    Raises:
        UnknownScenarioError: Such ids (how many, the first three and the first one's row).
        MissingColumnError, ColumnTypeError, InvalidValueError: No string ``scenario_id``
            column without nulls.
    """
    sids = checked_column(table, "scenario_id", path, "string", is_string_type)
    names = sids.unique().to_pylist()
    unknown = [sid for sid in names if sid not in known]
    if unknown:
        row = sids.to_pylist().index(unknown[0])
        raise UnknownScenarioError(f"{path}: {len(unknown)} scenario id(s) not in the "
                                   f"scenario shards {shards}, e.g. {unknown[:3]} (first at "
                                   f"row {row}); expected ids of that set")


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
        MissingColumnError, ColumnTypeError, PredictionShardError, StaleShardsError,
        EmptyInputError, OutputPathError: See the module docstring.
    """
    if not member_id or Path(member_id).name != member_id or member_id.startswith("."):
        raise InvalidValueError(f"member id {member_id!r}: expected a plain directory name")
    member_dir = out_dir / member_id
    refuse_overlap(member_dir, {"forecast file": path, "scenario shard set": shards},
                   "member directory")
    order, frames, manifest = scenario_frames(shards)
    steps = {f.future_steps for f in frames.values()}
    if len(steps) > 1:
        raise HorizonMismatchError(f"{shards}: scenarios of several horizons T={sorted(steps)}, "
                                   "expected one")
    future_steps = steps.pop() if steps else 0
    table = read_table(path)
    # Ids first: a stray scenario's rows would otherwise be blamed on its K, T or sum.
    refuse_unknown_ids(table, path, frames, shards)
    if fmt is ImportFormat.AV2:
        forecasts = _Forecasts.of_submission(Av2Submission.from_table(table, path,
                                                                      future_steps))
    else:
        forecasts = _group(read_plain_rows(path, future_steps, table), path)
    ids, k = forecasts.scenario_ids, forecasts.probs.shape[1]
    if not ids:
        # A member of no scenario and K=0 is one that cluster refuses: refuse it here.
        raise EmptyInputError(f"{path}: the file holds no forecast rows, expected one row per "
                              f"(scenario, mode) for the scenarios of {shards}")
    # An Argoverse 2 submission has checked this already, as a plain file has not.
    off = first_unnormalised(forecasts.probs)
    if off is not None:
        raise ProbabilitySumError(f"{path}: probabilities of scenario {ids[off[0]]} sum to "
                                  f"{off[1]:.6f}, expected 1 (within {SCORE_SUM_ATOL})")
    if forecasts.track_ids is not None:
        for i, sid in enumerate(ids):
            focal = frames[sid].focal_track_id
            for mode, track in enumerate(forecasts.track_ids[i]):
                if track != focal:
                    raise InvalidValueError(f"{path}: scenario {sid} mode {mode} predicts track "
                                            f"{track}, expected its focal track {focal}")
    position = {sid: i for i, sid in enumerate(ids)}
    missing = [sid for sid in frames if sid not in position]
    if missing and not allow_missing:
        raise PredictionShardError(f"{path}: no forecast for {len(missing)} scenario(s) of "
                                   f"{shards}, e.g. {missing[:3]}; pass --allow-missing to "
                                   f"import the {len(ids)} it forecasts (and cluster with "
                                   "--allow-missing-members)")
    rates = {frames[sid].sample_rate_hz for sid in ids}
    spec = ShardSetSpec(
        "predictions",
        {"member_id": member_id, "source": "import", "format": fmt.value,
         "allow_missing": allow_missing, "predictions_version": PREDICTIONS_VERSION},
        {"file": file_sha256(path),
         **{f"scenarios/{s['name']}": s["sha256"] for s in manifest["shards"]}},
        shard_size_of(manifest, str(shards)))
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
            write_prediction_shard(writer.path(name), _member_shard(forecasts, position,
                                                                    frames, have, member_id))
        entries.append({"name": name, "num_scenarios": len(have), "num_rows": len(have) * k})
    writer.finish(entries, num_scenarios=len(ids), member_id=member_id, num_modes=k,
                  future_steps=future_steps, predictions_version=PREDICTIONS_VERSION,
                  sample_rate_hz=rates.pop() if len(rates) == 1 else None,
                  imported_format=fmt.value)
    return summary


def _member_shard(forecasts: _Forecasts, position: dict[str, int],
                  frames: dict[str, ScenarioFrame], ids: list[str], member_id: str
                  ) -> Predictions:
    """One prediction shard: the forecasts of ``ids``, moved into their focal frames."""
    k, t = forecasts.xy_m.shape[1:3]
    xy = np.zeros((len(ids), k, t, 2), np.float32)
    probs = np.zeros((len(ids), k), np.float32)
    origin = np.zeros((len(ids), 2), np.float64)
    rotation = np.zeros(len(ids), np.float64)
    for i, sid in enumerate(ids):
        frame = frames[sid]
        j = position[sid]
        for mode in range(k):
            traj = forecasts.xy_m[j, mode]
            if forecasts.world[j, mode]:
                traj = to_frame(traj, frame.origin_xy_m, frame.rotation_rad)
            xy[i, mode] = traj
        probs[i] = forecasts.probs[j]
        origin[i], rotation[i] = frame.origin_xy_m, frame.rotation_rad
    return Predictions(member_id, ids, xy, probs, origin, rotation)
