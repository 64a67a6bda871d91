"""The Argoverse 2 motion-forecasting submission file, as one self-checking type.

The layout of the devkit's ``ChallengeSubmission`` (``av2.datasets.motion_forecasting.eval.
submission``): one Parquet row per (scenario, track, mode), world (map) frame::

    scenario_id             string
    track_id                string          the scenario's focal track
    probability             float64         the K probabilities of a (scenario, track) sum to 1
    predicted_trajectory_x  list<float64>   T positions, metres (T = 60: 6 s at 10 Hz)
    predicted_trajectory_y  list<float64>

:class:`Av2Submission` is that file in memory, validated when constructed (as the devkit's
``ChallengeSubmission.__post_init__``); :meth:`Av2Submission.from_parquet` reads a file of any
writer (pyarrow, polars, pandas: float32 or integer values, large or fixed-size lists,
dictionary-encoded strings) and names the file and row of every fault;
:meth:`Av2Submission.to_parquet` writes one atomically, rows scenario by scenario, modes in the
given order. One error type per fault: :class:`~teachers.errors.MissingColumnError`,
:class:`~teachers.errors.ColumnTypeError`, :class:`~teachers.errors.HorizonMismatchError` (a
trajectory of another step count), :class:`~teachers.errors.InvalidValueError` (NaN/inf, nulls,
positions beyond 1e7 m in a file read, negative probabilities, empty ids, tracks of differing
K),
:class:`~teachers.errors.ProbabilitySumError`, :class:`~teachers.errors.DuplicateIdError` and
:class:`~teachers.errors.InputFormatError` (unreadable file, arrays of disagreeing shapes).

Two tolerances on a probability sum: everything this package reads (this layout as prediction
shards) accepts ``|sum - 1| <= SCORE_SUM_ATOL`` (1e-3); a file it writes meets the devkit's own
check, ``np.isclose(sum, 1)``, within :data:`AV2_PROB_SUM_ATOL` (1e-5).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from teachers.data.formats.predictions import SCORE_SUM_ATOL, first_unnormalised
from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M
from teachers.data.formats.shards import atomic_write_parquet
from teachers.errors import (
    ColumnTypeError,
    DuplicateIdError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    ProbabilitySumError,
)

AV2_PRED_STEPS = 60
"""Future steps of an Argoverse 2 forecast (6 s at 10 Hz)."""

#: The devkit's tolerance on a probability sum (``np.isclose``): what a written file meets.
AV2_PROB_SUM_ATOL = 1e-5

#: The Argoverse 2 submission layout (``av2.datasets.motion_forecasting.eval.submission``).
SUBMISSION_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("probability", pa.float64(), nullable=False),
        pa.field("predicted_trajectory_x", pa.list_(pa.float64()), nullable=False),
        pa.field("predicted_trajectory_y", pa.list_(pa.float64()), nullable=False),
    ]
)


@dataclass(frozen=True, eq=False)
class Av2Submission:
    """Forecasts of ``S`` (scenario, track) pairs, ``K`` modes of ``T`` steps each.

    ``T`` is 60 in a challenge file (:meth:`to_parquet` writes no other); the type holds any
    ``T`` so that forecasts in this layout for other datasets' scenarios import too.

    Attributes:
        scenario_ids: ``S`` scenario ids, non-empty strings.
        track_ids: ``S`` track ids, non-empty strings; (scenario, track) pairs are unique.
        pred_xy_m: ``[S, K, T, 2]`` float64 world-frame positions, metres, finite, ``K >= 1``.
        probs: ``[S, K]`` float64 mode probabilities, >= 0, rows summing to 1 within
            ``SCORE_SUM_ATOL``.

    Raises:
        InputFormatError: From :meth:`validate`.
    """

    scenario_ids: list[str]
    track_ids: list[str]
    pred_xy_m: np.ndarray
    probs: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenario_ids", list(self.scenario_ids))
        object.__setattr__(self, "track_ids", list(self.track_ids))
        object.__setattr__(self, "pred_xy_m", np.asarray(self.pred_xy_m, np.float64))
        object.__setattr__(self, "probs", np.asarray(self.probs, np.float64))
        self.validate()

    @property
    def num_modes(self) -> int:
        """``K``, the modes of every (scenario, track)."""
        return int(self.pred_xy_m.shape[1])

    @property
    def future_steps(self) -> int:
        """``T``, the steps of every trajectory."""
        return int(self.pred_xy_m.shape[2])

    def validate(self) -> None:
        """Check shapes, ids, finiteness and probabilities; messages name the scenario.

        Raises:
            InputFormatError: Arrays of disagreeing shapes, or no modes.
            InvalidValueError: An empty or non-string id, a NaN/inf position, a negative or
                non-finite probability.
            ProbabilitySumError: A scenario's probabilities not summing to 1.
            DuplicateIdError: A (scenario_id, track_id) pair occurring twice.
        """
        pred, probs = self.pred_xy_m, self.probs
        if pred.ndim != 4 or pred.shape[-1] != 2 or (pred.shape[0] and pred.shape[1] == 0):
            raise InputFormatError(f"pred_xy_m has shape {pred.shape}, expected "
                                   "[S, K >= 1, T, 2]")
        num, modes = pred.shape[:2]
        if probs.shape != (num, modes):
            raise InputFormatError(f"probs has shape {probs.shape}, expected [S, K] = "
                                   f"{[num, modes]}")
        for name, ids in (("scenario_ids", self.scenario_ids), ("track_ids", self.track_ids)):
            if len(ids) != num:
                raise InputFormatError(f"{name}: {len(ids)} ids, expected S={num} (one per "
                                       "(scenario, track) of pred_xy_m)")
            for i, value in enumerate(ids):
                if not isinstance(value, str) or not value:
                    raise InvalidValueError(f"{name}: entry {i} is {value!r}, expected a "
                                            "non-empty str")
        finite = np.isfinite(pred).all(axis=(1, 2, 3))
        if not finite.all():
            raise InvalidValueError(f"scenario {self.scenario_ids[int(np.argmin(finite))]}: "
                                    "trajectory holds NaN or inf, expected finite metres")
        good = (np.isfinite(probs) & (probs >= 0)).all(axis=1)
        if not good.all():
            i = int(np.argmin(good))
            raise InvalidValueError(f"scenario {self.scenario_ids[i]}: probabilities "
                                    f"{probs[i].tolist()}, expected finite numbers >= 0")
        off = first_unnormalised(probs)
        if off is not None:
            raise ProbabilitySumError(f"probabilities of scenario {self.scenario_ids[off[0]]} "
                                      f"sum to {off[1]:.6f}, expected 1 (within "
                                      f"{SCORE_SUM_ATOL})")
        seen: set[tuple[str, str]] = set()
        for key in zip(self.scenario_ids, self.track_ids, strict=True):
            if key in seen:
                raise DuplicateIdError(f"scenario {key[0]!r}: track {key[1]!r} is predicted "
                                       "twice")
            seen.add(key)

    @classmethod
    def from_parquet(cls, path: Path, future_steps: int = AV2_PRED_STEPS) -> Av2Submission:
        """Read and check a submission file.

        Rows of a (scenario, track) need not be contiguous; pairs come in the order of their
        first row, modes in row order.

        Args:
            path: The Parquet file.
            future_steps: ``T`` every trajectory must have.

        Returns:
            The submission.

        Raises:
            MissingColumnError, ColumnTypeError, HorizonMismatchError, InvalidValueError,
            ProbabilitySumError, InputFormatError: See the module docstring; messages name
                the file, and the row where a row is at fault.
        """
        return cls.from_table(read_table(path), path, future_steps)

    @classmethod
    def from_table(cls, table: pa.Table, path: Path,
                   future_steps: int = AV2_PRED_STEPS) -> Av2Submission:
        """A submission from its file's table (read by :func:`read_table`).

        Same checks and errors as :meth:`from_parquet`; ``path`` names the file in them.
        """
        sids, probs, xy = trajectory_rows(
            table, path, ("scenario_id", "probability", "predicted_trajectory_x",
                          "predicted_trajectory_y"), future_steps)
        tracks = checked_column(table, "track_id", path, "string", is_string_type).to_pylist()
        first: dict[tuple[str, str], int] = {}
        group = np.asarray([first.setdefault(key, len(first))
                            for key in zip(sids, tracks, strict=True)], np.int64)
        keys = list(first)
        counts = np.bincount(group, minlength=len(keys))
        k = int(counts[0]) if len(counts) else 0
        if np.any(counts != k):
            i = int(np.flatnonzero(counts != k)[0])
            raise InvalidValueError(f"{path}: scenario {keys[i][0]} has {int(counts[i])} "
                                    f"modes, scenario {keys[0][0]} has {k}; expected the same "
                                    "K for all")
        # Each pair has exactly K rows: sorting rows stably by pair lays them out [S, K].
        index = np.argsort(group, kind="stable").reshape(len(keys), k)
        try:
            return cls([key[0] for key in keys], [key[1] for key in keys],
                       xy[index], probs[index])
        except InputFormatError as err:
            raise type(err)(f"{path}: {err}") from err

    def to_table(self) -> pa.Table:
        """The submission as a table of :data:`SUBMISSION_SCHEMA`, ``S * K`` rows.

        Raises:
            HorizonMismatchError: ``T`` is not 60.
            InputFormatError: No modes.
            ProbabilitySumError: Probabilities off 1 by more than the devkit allows.
        """
        num, modes = len(self.scenario_ids), self.num_modes
        if self.future_steps != AV2_PRED_STEPS:
            raise HorizonMismatchError(f"pred_xy_m has shape {self.pred_xy_m.shape}: T="
                                       f"{self.future_steps} steps, an Argoverse 2 submission "
                                       f"needs T={AV2_PRED_STEPS}")
        if modes == 0:
            raise InputFormatError(f"pred_xy_m has shape {self.pred_xy_m.shape}, expected "
                                   "K >= 1 modes")
        off = first_unnormalised(self.probs, AV2_PROB_SUM_ATOL)
        if off is not None:
            raise ProbabilitySumError(f"probabilities of scenario {self.scenario_ids[off[0]]} "
                                      f"sum to {off[1]:.6f}, expected 1 within "
                                      f"{AV2_PROB_SUM_ATOL:g} (the devkit's tolerance)")
        offsets = pa.array(np.arange(num * modes + 1, dtype=np.int32) * AV2_PRED_STEPS)
        return pa.Table.from_arrays(
            [
                pa.array(np.repeat(self.scenario_ids, modes).tolist(), pa.string()),
                pa.array(np.repeat(self.track_ids, modes).tolist(), pa.string()),
                pa.array(self.probs.reshape(-1), pa.float64()),
                pa.ListArray.from_arrays(offsets, pa.array(self.pred_xy_m[..., 0].reshape(-1))),
                pa.ListArray.from_arrays(offsets, pa.array(self.pred_xy_m[..., 1].reshape(-1))),
            ],
            schema=SUBMISSION_SCHEMA,
        )

    def to_parquet(self, path: Path) -> None:
        """Write the submission atomically (temporary name, then rename); nothing on error.

        Args:
            path: Output ``.parquet`` path.

        Raises:
            HorizonMismatchError, InputFormatError, ProbabilitySumError: From
                :meth:`to_table`.
        """
        atomic_write_parquet(Path(path), self.to_table())


# ----------------------------------------------------------------------------- column checks
# Shared with the other forecast layout this package reads (teachers predictions import).


def read_table(path: Path) -> pa.Table:
    """The Parquet file ``path`` as a table.

    Raises:
        InputFormatError: Not a readable Parquet file.
    """
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: not a readable Parquet file ({err})") from err


def is_string_type(dtype: pa.DataType) -> bool:
    """Whether ``dtype`` is a (large) string."""
    return bool(pa.types.is_string(dtype) or pa.types.is_large_string(dtype))


def is_float_list_type(dtype: pa.DataType) -> bool:
    """Whether ``dtype`` is a (large, fixed-size) list of floating-point or integer values."""
    return bool((pa.types.is_list(dtype) or pa.types.is_large_list(dtype)
                 or pa.types.is_fixed_size_list(dtype))
                and (pa.types.is_floating(dtype.value_type)
                     or pa.types.is_integer(dtype.value_type)))


def checked_column(table: pa.Table, name: str, path: Path, kind: str,
                   is_type: Callable[[pa.DataType], bool]) -> pa.Array:
    """Column ``name`` of ``table`` in one chunk, dictionary-decoded, of a type ``is_type`` takes.

    Args:
        table: The file's table.
        name: The column.
        path: The file, for messages.
        kind: The expected type in words, for messages.
        is_type: Whether a column type is acceptable.

    Raises:
        MissingColumnError: No such column.
        ColumnTypeError: A column of another type.
        InvalidValueError: A null.
    """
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


def trajectory_rows(table: pa.Table, path: Path, columns: Sequence[str], future_steps: int
                    ) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The scenario ids, probabilities and trajectories of a forecast file, row by row.

    Args:
        table: The file's table, ``R`` rows.
        path: The file, for messages.
        columns: Its (scenario id, probability, x, y) column names.
        future_steps: ``T`` every trajectory must have.

    Returns:
        ``R`` scenario ids, ``[R]`` float64 probabilities and ``[R, T, 2]`` float64
        positions, metres.

    Raises:
        MissingColumnError, ColumnTypeError: A column is missing or of another type.
        HorizonMismatchError: A trajectory of another step count (names the row).
        InvalidValueError: Nulls, NaN/inf positions or ones beyond
            :data:`~teachers.data.formats.scenario.MAX_ABS_COORDINATE_M`, negative or
            non-finite probabilities.
    """
    sid_name, prob_name, x_name, y_name = columns
    sids = checked_column(table, sid_name, path, "string", is_string_type).to_pylist()
    probs = checked_column(table, prob_name, path, "floating point",
                           pa.types.is_floating).to_numpy(zero_copy_only=False).astype(np.float64)
    coords = []
    for name in (x_name, y_name):
        lists = checked_column(table, name, path, "a list of floats", is_float_list_type)
        lengths = pc.list_value_length(lists).to_numpy(zero_copy_only=False)
        wrong = lengths != future_steps
        if wrong.any():
            row = int(np.argmax(wrong))
            raise HorizonMismatchError(f"{path}: row {row} (scenario {sids[row]}) has "
                                       f"{int(lengths[row])} steps in {name!r}, expected "
                                       f"T={future_steps}")
        values = pc.list_flatten(lists).to_numpy(zero_copy_only=False).astype(np.float64)
        coords.append(values.reshape(len(lengths), future_steps))
    xy = np.stack(coords, axis=-1)
    bad = ~np.isfinite(xy).all(axis=(1, 2))
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) trajectory holds "
                                "NaN or inf, expected finite metres")
    # Beyond 1e7 m is a unit or encoding error, and a k-means over it (or its float32 shard)
    # would collapse or overflow.
    reach = np.abs(xy).max(axis=(1, 2)) if len(xy) else np.zeros(0)
    bad = reach > MAX_ABS_COORDINATE_M
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) trajectory reaches "
                                f"|xy| = {reach[row]:.6g} m, expected at most "
                                f"{MAX_ABS_COORDINATE_M:g} m (metres in a local or projected "
                                "frame)")
    bad = ~np.isfinite(probs) | (probs < 0)
    if bad.any():
        row = int(np.argmax(bad))
        raise InvalidValueError(f"{path}: row {row} (scenario {sids[row]}) has probability "
                                f"{probs[row]}, expected a finite number >= 0")
    return sids, probs, xy
