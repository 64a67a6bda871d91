"""Prediction shards: every member's K trajectories and scores per scenario.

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
member's manifest. Members of different K cluster together (:func:`stack_members`).

Float columns are written with byte-stream-split encoding and lz4: measured here, zstd made
files barely smaller than lz4 (random-walk trajectories leave little to compress) but read at
about 60 % of pyarrow's default speed, lz4 faster than the default (see
``bench/bench_prediction_shards.py`` for the sizes and speeds measured).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from teachers.data.formats.shards import atomic_write_parquet, check_header, read_shard_table
from teachers.errors import PredictionShardError, SchemaError

PREDICTIONS_VERSION = 1
#: Tolerance on the sum of a member's scores for one scenario.
SCORE_SUM_ATOL = 1e-3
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


@dataclass(frozen=True, eq=False)
class Predictions:
    """One member's predictions for ``S`` scenarios, validated when constructed.

    Attributes:
        member_id: The member.
        scenario_ids: ``S`` scenario ids, unique.
        pred_xy_m: ``[S, K, T, 2]`` float32, focal agent frame, metres, finite.
        probs: ``[S, K]`` float32, non-negative, rows sum to 1 (within ``SCORE_SUM_ATOL``).
        origin_xy_m: ``[S, 2]`` float64 frame origins in the source frame.
        rotation_rad: ``[S]`` float64 frame rotations.

    Raises:
        PredictionShardError: From :meth:`validate`.
    """

    member_id: str
    scenario_ids: list[str]
    pred_xy_m: np.ndarray
    probs: np.ndarray
    origin_xy_m: np.ndarray
    rotation_rad: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, finiteness and scores; messages name the scenario and mode.

        Raises:
            PredictionShardError: Shapes that disagree, duplicate scenario ids, NaN/inf
                trajectories, negative or non-finite scores, scores not summing to 1.
        """
        s = len(self.scenario_ids)
        xy, probs = self.pred_xy_m, self.probs
        if xy.ndim != 4 or xy.shape[0] != s or xy.shape[-1] != 2:
            raise PredictionShardError(f"member {self.member_id}: pred_xy_m has shape "
                                       f"{xy.shape}, expected [S={s}, K, T, 2]")
        k = xy.shape[1]
        for name, arr, shape in (("probs", probs, (s, k)), ("origin_xy_m", self.origin_xy_m,
                                 (s, 2)), ("rotation_rad", self.rotation_rad, (s,))):
            if arr.shape != shape:
                raise PredictionShardError(f"member {self.member_id}: {name} has shape "
                                           f"{arr.shape}, expected {list(shape)}")
        dup = first_duplicate(self.scenario_ids)
        if dup is not None:
            raise PredictionShardError(f"scenario {dup} rows are split or duplicated")
        finite = np.isfinite(xy).all(axis=(2, 3))
        if not finite.all():
            i, m = (int(v[0]) for v in np.nonzero(~finite))
            raise PredictionShardError(f"scenario {self.scenario_ids[i]} mode {m} trajectory "
                                       "holds NaN or inf")
        good = (np.isfinite(probs) & (probs >= 0)).all(axis=1)
        if not good.all():
            bad = self.scenario_ids[int(np.flatnonzero(~good)[0])]
            raise PredictionShardError(f"scenario {bad} has a negative or non-finite score")
        off = first_unnormalised(probs)
        if off is not None:
            raise PredictionShardError(f"scenario {self.scenario_ids[off[0]]} scores sum to "
                                       f"{off[1]:.4f}, expected 1")


@dataclass(frozen=True, eq=False)
class EnsembleChunk:
    """All members' predictions for ``S`` scenarios, ``N`` members, up to ``K`` modes each.

    Members may predict different numbers of modes ``K_n`` (other backbones, imported
    submissions): ``K`` is the largest, and a member's modes ``K_n .. K-1`` are padding
    (``mode_present`` False, trajectory and probability 0), which the cluster stage drops.

    Attributes:
        scenario_ids: ``S`` scenario ids.
        member_ids: ``N`` member ids, sorted.
        pred_xy_m: ``[S, N, K, T, 2]`` float32, focal agent frame, metres (0 where absent).
        probs: ``[S, N, K]`` float32 (0 where absent).
        present: ``[S, N]`` bool, whether member n predicted scenario s.
        origin_xy_m: ``[S, 2]`` float64.
        rotation_rad: ``[S]`` float64.
        mode_present: ``[N, K]`` bool, whether member n has mode k (all True for equal K).
    """

    scenario_ids: list[str]
    member_ids: list[str]
    pred_xy_m: np.ndarray
    probs: np.ndarray
    present: np.ndarray
    origin_xy_m: np.ndarray
    rotation_rad: np.ndarray
    mode_present: np.ndarray

    @property
    def member_modes(self) -> dict[str, int]:
        """Member id -> its number of modes ``K_n``."""
        return {m: int(n) for m, n in zip(self.member_ids, self.mode_present.sum(axis=1),
                                          strict=True)}

    def pooled(self) -> tuple[np.ndarray, np.ndarray]:
        """Every member's real modes side by side, padding dropped.

        Returns:
            ``[S, P, T, 2]`` trajectories and ``[S, P]`` probabilities, ``P = sum_n K_n``,
            member by member (for equal K exactly ``pred_xy_m`` and ``probs`` reshaped).
        """
        s, n, k, t, _ = self.pred_xy_m.shape
        keep = self.mode_present.reshape(-1)
        xy, probs = self.pred_xy_m.reshape(s, n * k, t, 2), self.probs.reshape(s, n * k)
        if keep.all():
            return xy, probs
        return xy[:, keep], probs[:, keep]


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


def first_unnormalised(probs: np.ndarray, atol: float = SCORE_SUM_ATOL
                       ) -> tuple[int, float] | None:
    """``(row, sum)`` of the first row of ``probs [S, K]`` not summing to 1 within ``atol``."""
    sums = probs.sum(axis=1)
    off = np.flatnonzero(np.abs(sums - 1) > atol)
    return (int(off[0]), float(sums[off[0]])) if len(off) else None


def first_duplicate(ids: list[str]) -> str | None:
    """The first id of ``ids`` that occurs more than once, or None."""
    if len(set(ids)) == len(ids):
        return None
    seen = Counter(ids)
    return next(x for x in ids if seen[x] > 1)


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


#: Largest disagreement of two members' frame origins (m) and rotations (rad) for a scenario.
FRAME_ATOL_M = 1e-6
FRAME_ATOL_RAD = 1e-9


def stack_members(preds: list[Predictions], allow_missing: bool = False,
                  where: str = "") -> EnsembleChunk:
    """Stack members' predictions of the same scenarios into one chunk.

    Members may predict different numbers of modes (padded, see :class:`EnsembleChunk`);
    they must agree on ``T`` and on each scenario's focal frame.

    Args:
        preds: One entry per member (any order; sorted by member id here).
        allow_missing: Accept scenarios some members did not predict (marked absent in
            ``present``); otherwise such a scenario is an error.
        where: Text naming the shard, for messages.

    Raises:
        PredictionShardError: Duplicate member ids, differing T, members whose frames of a
            scenario differ, or (without ``allow_missing``) a scenario missing from some
            member.
    """
    if not preds:
        raise PredictionShardError(f"{where}: no member predictions to stack")
    preds = sorted(preds, key=lambda p: p.member_id)
    member_ids = [p.member_id for p in preds]
    if len(set(member_ids)) != len(member_ids):
        raise PredictionShardError(f"{where}: member ids {member_ids} are not unique")
    shapes = {p.pred_xy_m.shape[2:] for p in preds if len(p.scenario_ids)}
    if len(shapes) > 1:
        raise PredictionShardError(f"{where}: members predict different [T, 2]: {shapes}")
    scenario_ids = list(dict.fromkeys(sid for p in preds for sid in p.scenario_ids))
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    t, _ = shapes.pop() if shapes else (0, 2)
    modes = [p.pred_xy_m.shape[1] for p in preds]
    k = max(modes)
    s, n = len(scenario_ids), len(preds)
    pred_xy = np.zeros((s, n, k, t, 2), np.float32)
    probs = np.zeros((s, n, k), np.float32)
    present = np.zeros((s, n), bool)
    mode_present = np.arange(k)[None, :] < np.asarray(modes)[:, None]
    origin = np.zeros((s, 2), np.float64)
    rotation = np.zeros(s, np.float64)
    framed = np.zeros(s, bool)
    for j, p in enumerate(preds):
        rows = np.asarray([position[sid] for sid in p.scenario_ids], np.int64)
        kj = modes[j]
        pred_xy[rows, j, :kj], probs[rows, j, :kj], present[rows, j] = p.pred_xy_m, p.probs, True
        seen = rows[framed[rows]]
        if len(seen):
            _check_frames(origin[seen], rotation[seen], p, rows, framed, where)
        origin[rows], rotation[rows], framed[rows] = p.origin_xy_m, p.rotation_rad, True
    if not allow_missing and not present.all():
        i, j = (int(v[0]) for v in np.nonzero(~present))
        raise PredictionShardError(f"{where}: member {member_ids[j]} has no prediction for "
                                   f"scenario {scenario_ids[i]} (pass allow_missing to cluster "
                                   "the members that have one)")
    return EnsembleChunk(scenario_ids, member_ids, pred_xy, probs, present, origin, rotation,
                         mode_present)


def _check_frames(origin_xy_m: np.ndarray, rotation_rad: np.ndarray, pred: Predictions,
                  rows: np.ndarray, framed: np.ndarray, where: str) -> None:
    """Raise unless ``pred``'s frames agree with those stacked before it (``[R, 2]``, ``[R]``)."""
    mine = framed[rows]
    d_xy = np.abs(pred.origin_xy_m[mine] - origin_xy_m).max(axis=1)
    d_rot = np.abs(np.angle(np.exp(1j * (pred.rotation_rad[mine] - rotation_rad))))
    bad = (d_xy > FRAME_ATOL_M) | (d_rot > FRAME_ATOL_RAD)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        sid = [sid for sid, m in zip(pred.scenario_ids, mine, strict=True) if m][i]
        raise PredictionShardError(f"{where}: member {pred.member_id} predicts scenario {sid} "
                                   f"in another focal frame (origin off by {d_xy[i]:.3g} m, "
                                   f"rotation by {d_rot[i]:.3g} rad) than the members before "
                                   "it; every member must use the scenario's reference frame")
