"""Prediction shards: every member's K trajectories and scores per scenario, on disk.

The types are :mod:`teachers.data.formats.predictions`.

Layout: ``PRED/<member_id>/shard-NNNNN.parquet`` plus a ``manifest.json`` per member; prediction
shard ``NNNNN`` holds the scenarios of scenario shard ``NNNNN`` in the same order, so the
cluster stage stacks shard ``NNNNN`` of every member into one chunk.

Schema, version 1 (one row per scenario, member and mode)::

    scenario_id    string
    member_id      string
    mode           int32                       0 .. K-1
    score          float32                     the member's probability of the mode; the K
                                               scores of a (scenario, member) sum to 1
    trajectory_xy  fixed_size_list<float32>    T*2 values (x0, y0, x1, y1, ...), metres, in the
                                               focal agent frame of the scenario's reference
                                               window: the frame the model predicts in and the
                                               trainer reads teacher targets in, so clustering
                                               and training need no transform, and k-means
                                               distances do not depend on map coordinates
    origin_x_m     float64                     frame origin in the scenario's source frame
    origin_y_m     float64
    rotation_rad   float64                     frame x axis in the source frame; source =
                                               R(rotation) @ xy + origin

The Parquet key-value metadata must hold ``teachers.predictions_version`` (1) and
``teachers.future_steps`` (T); a shard without them is refused (:func:`read_prediction_shard`).
Forecasts made elsewhere are best brought in with ``teachers predictions import``
(:mod:`teachers.data.tools.import_predictions`, docs/BYO.md), which writes these shards and the
member's manifest. Members of different K cluster together
(:func:`~teachers.data.formats.predictions.stack_members`).

Float columns are written with byte-stream-split encoding and lz4: measured here, zstd made
files barely smaller than lz4 (random-walk trajectories leave little to compress) but read at
about 60 % of pyarrow's default speed, lz4 faster than the default (see
``bench/bench_prediction_shards.py`` for the sizes and speeds measured).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from teachers.data.formats.predictions import Predictions, first_duplicate
from teachers.data.formats.shards import atomic_write_parquet, check_header, read_shard_table
from teachers.errors import PredictionShardError, SchemaError

PREDICTIONS_VERSION = 1
FLOAT_COLUMNS = ["score", "trajectory_xy", "origin_x_m", "origin_y_m", "rotation_rad"]


def predictions_schema(future_steps: int) -> pa.Schema:
    """Arrow schema of a prediction shard for ``T = future_steps``."""
    return pa.schema(
        [("scenario_id", pa.string()), ("member_id", pa.string()), ("mode", pa.int32()),
         ("score", pa.float32()), ("trajectory_xy", pa.list_(pa.float32(), 2 * future_steps)),
         ("origin_x_m", pa.float64()), ("origin_y_m", pa.float64()),
         ("rotation_rad", pa.float64())],
        metadata={b"teachers.predictions_version": str(PREDICTIONS_VERSION).encode(),
                  b"teachers.future_steps": str(future_steps).encode()},
    )


def predictions_to_table(pred: Predictions) -> pa.Table:
    """Encode one member's predictions as a prediction-shard table."""
    s, k, t, _ = pred.pred_xy_m.shape
    flat = np.ascontiguousarray(pred.pred_xy_m, np.float32).reshape(-1)
    traj = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 2 * t)
    # Repeat the S ids (and the one member id) K times in Arrow, not as S*K Python strings.
    row_scenario = pa.array(np.repeat(np.arange(s, dtype=np.int64), k))
    return pa.Table.from_arrays(
        [pa.array(pred.scenario_ids, pa.string()).take(row_scenario),
         pa.array([pred.member_id], pa.string()).take(pa.array(np.zeros(s * k, np.int64))),
         pa.array(np.tile(np.arange(k, dtype=np.int32), s), pa.int32()),
         pa.array(np.asarray(pred.probs, np.float32).reshape(-1), pa.float32()),
         traj,
         pa.array(np.repeat(pred.origin_xy_m[:, 0], k).astype(np.float64), pa.float64()),
         pa.array(np.repeat(pred.origin_xy_m[:, 1], k).astype(np.float64), pa.float64()),
         pa.array(np.repeat(pred.rotation_rad, k).astype(np.float64), pa.float64())],
        schema=predictions_schema(t))


def write_prediction_shard(path: Path, pred: Predictions) -> None:
    """Write one member's prediction shard atomically (byte-stream-split + lz4 floats)."""
    atomic_write_parquet(path, predictions_to_table(pred), compression="lz4",
                         use_byte_stream_split=FLOAT_COLUMNS,
                         use_dictionary=["scenario_id", "member_id"])


def _run_starts(ids: pa.ChunkedArray) -> np.ndarray:
    """Row indices where a run of equal scenario ids starts (compared in Arrow, vectorised)."""
    n = len(ids)
    if n == 0:
        return np.zeros(0, np.int64)
    if ids.null_count:
        # Object comparison treats null == null, as Arrow's not_equal (null result) does not.
        values = ids.to_numpy(zero_copy_only=False)
        change = values[1:] != values[:-1]
    else:
        change = pc.not_equal(ids.slice(1), ids.slice(0, n - 1)).to_numpy(zero_copy_only=False)
    return np.flatnonzero(np.concatenate([[True], change]))


def read_prediction_shard(path: Path, future_steps: int) -> Predictions:
    """Read and validate one member's prediction shard.

    Raises:
        SchemaVersionError: Another version or horizon.
        SchemaError: Missing columns or other types (schema drift).
        PredictionShardError: Several members in one shard, NaN/inf trajectories, negative
            scores, scores of a scenario not summing to 1, duplicate (scenario, mode) rows,
            or scenarios with differing mode counts.
    """
    table = read_shard_table(path)
    check_header(path, table.schema.metadata, "predictions", PREDICTIONS_VERSION,
                 future_steps)
    for expected in predictions_schema(future_steps):
        if expected.name not in table.column_names:
            raise SchemaError(f"{path}: missing column {expected.name!r}")
        if table.schema.field(expected.name).type != expected.type:
            raise SchemaError(f"{path}: column {expected.name!r} has type "
                              f"{table.schema.field(expected.name).type}, expected "
                              f"{expected.type}")
    members = pc.unique(table.column("member_id")).to_pylist()
    if len(members) != 1:
        raise PredictionShardError(f"{path}: holds members {members[:5]}, expected exactly one")
    id_column = table.column("scenario_id")
    mode = table.column("mode").to_numpy()
    score = table.column("score").to_numpy().astype(np.float32)
    traj = pc.list_flatten(table.column("trajectory_xy")).to_numpy().reshape(
        -1, future_steps, 2)
    # Rows of a scenario are contiguous and ordered by mode (as written); check, don't assume.
    starts = _run_starts(id_column)
    counts = np.diff(np.append(starts, table.num_rows))
    scenario_ids = [str(x) for x in id_column.take(pa.array(starts)).to_pylist()]
    dup = first_duplicate(scenario_ids)
    if dup is not None:
        raise PredictionShardError(f"{path}: scenario {dup} rows are split or duplicated")
    k = int(counts[0]) if len(counts) else 0
    if np.any(counts != k):
        i = int(np.flatnonzero(counts != k)[0])
        raise PredictionShardError(f"{path}: scenario {scenario_ids[i]} has {int(counts[i])} "
                                   f"modes, expected {k}")
    expected_mode = np.tile(np.arange(k), len(starts))
    if not np.array_equal(mode, expected_mode):
        bad_row = int(np.flatnonzero(mode != expected_mode)[0])
        raise PredictionShardError(f"{path}: scenario {id_column[bad_row].as_py()} modes are "
                                   f"duplicated or out of order (row {bad_row} has mode "
                                   f"{mode[bad_row]})")
    probs = score.reshape(-1, k) if k else np.zeros((0, 0), np.float32)
    origin = np.stack([table.column("origin_x_m").to_numpy()[starts],
                       table.column("origin_y_m").to_numpy()[starts]], axis=1)
    try:
        return Predictions(members[0] if members else "", scenario_ids,
                           traj.reshape(len(starts), k, future_steps, 2), probs,
                           origin, table.column("rotation_rad").to_numpy()[starts])
    except PredictionShardError as err:
        raise PredictionShardError(f"{path}: {err}") from err
