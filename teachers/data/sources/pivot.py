"""Long track tables (one row per track and step) pivoted into step-aligned ``[A, W]`` arrays.

Shapes: ``R`` rows, ``A`` tracks, ``W`` steps. A reader turns its table into per-row arrays
(``track_of_row [R]`` indices into ``A`` track ids, ``step_of_row [R]`` step indices and one
value array per column), checks them with the functions here and gets back ``valid [A, W]``
and one ``[A, W, ...]`` array per column, zero where a track has no row. Index arithmetic
only, no per-row Python. The Argoverse 1 and 2 readers and the CommonRoad reader use it; each
keeps its own order of checks, so a file with several faults reports the same first one.

Every error names ``where`` (file and scenario), the track and what was expected;
``step_name`` is the reader's word for a step (``"step"``, ``"timestep"``).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import DTypeLike

from teachers.errors import DuplicateIdError, InvalidValueError, TrackTooShortError


def encode_column(column: pa.Array) -> tuple[list[str], np.ndarray]:
    """Distinct values of a column and each row's index into them.

    Args:
        column: ``[R]`` values (a contiguous array, not a chunked one), or a dictionary array
            of them (a string column read from Parquet as dictionary: no string is hashed).

    Returns:
        The distinct values in order of first appearance and ``[R]`` int64 indices.
    """
    if pa.types.is_dictionary(column.type):
        encoded = None if column.null_count else _first_appearance_codes(column)
        if encoded is not None:
            return encoded
        column = column.dictionary_decode()
    encoded = pc.dictionary_encode(column)
    return encoded.dictionary.to_pylist(), encoded.indices.to_numpy().astype(np.int64)


def _first_appearance_codes(column: pa.DictionaryArray) -> tuple[list[str], np.ndarray] | None:
    # The dictionary's entries that occur, renumbered in order of first use; None where two
    # of them hold one value (the caller then encodes the values themselves).
    codes = column.indices.to_numpy().astype(np.int64)
    entries = column.dictionary.to_pylist()
    num_rows, size = len(codes), len(entries)
    first = np.full(size, num_rows, np.int64)
    first[codes[::-1]] = np.arange(num_rows - 1, -1, -1)  # reverse order: the earliest wins
    used = np.flatnonzero(first < num_rows)
    used = used[np.argsort(first[used], kind="stable")]
    if len(set(entries)) != size:
        return None
    if len(used) == size and not np.any(used != np.arange(size)):
        return entries, codes  # a Parquet writer's dictionary: already in order of first use
    renumber = np.zeros(size, np.int64)
    renumber[used] = np.arange(len(used))
    return [entries[i] for i in used.tolist()], renumber[codes]


def first_rows(group_of_row: np.ndarray, num_groups: int) -> np.ndarray:
    """Index of each group's first row.

    Args:
        group_of_row: ``[R]`` int64 group per row, every group in ``[0, num_groups)`` present.
        num_groups: ``G``.

    Returns:
        ``[G]`` int64 row indices.
    """
    # Assigning in reverse leaves the earliest write.
    first = np.zeros(num_groups, np.int64)
    first[group_of_row[::-1]] = np.arange(len(group_of_row) - 1, -1, -1)
    return first


def check_finite(columns: Mapping[str, np.ndarray], track_of_row: np.ndarray,
                 track_ids: list[str], where: str, at_row: Callable[[int], str]) -> None:
    """Refuse NaN and infinite values, naming the first one's column, track and row.

    Args:
        columns: Column name -> ``[R]`` values, checked in this order.
        track_of_row: ``[R]`` track index per row.
        track_ids: ``A`` track ids.
        where: File and scenario, for the message.
        at_row: Row index -> where in the file it is (``"in data row 7"``, ``"at timestep 3"``).

    Raises:
        InvalidValueError: A value is not finite.
    """
    for name, values in columns.items():
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.argmax(bad))
            raise InvalidValueError(f"{where}: track {track_ids[track_of_row[row]]} has "
                                    f"{name}={values[row]} {at_row(row)}, expected a finite "
                                    "number")


def num_steps_of(step_of_row: np.ndarray, track_of_row: np.ndarray, track_ids: list[str],
                 where: str, step_name: str = "step") -> int:
    """``W``, one past the largest step, after refusing negative steps.

    Args:
        step_of_row: ``[R]`` int64 step per row, ``R >= 1``.
        track_of_row: ``[R]`` track index per row.
        track_ids: ``A`` track ids.
        where: File and scenario, for the message.
        step_name: The reader's word for a step.

    Raises:
        InvalidValueError: A step is negative.
    """
    if step_of_row.min() < 0:
        row = int(np.argmin(step_of_row))
        raise InvalidValueError(f"{where}: track {track_ids[track_of_row[row]]} has {step_name} "
                                f"{int(step_of_row[row])}, expected {step_name}s >= 0")
    return int(step_of_row.max()) + 1


def pivot_rows(track_of_row: np.ndarray, step_of_row: np.ndarray, track_ids: list[str],
               num_steps: int, columns: Mapping[str, tuple[np.ndarray, DTypeLike]], where: str,
               step_name: str = "step", cell_name: str | None = None,
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Scatter rows into ``[A, W]`` arrays, refusing two rows for one (track, step).

    Args:
        track_of_row: ``[R]`` int64 track index per row, in ``[0, A)``.
        step_of_row: ``[R]`` int64 step per row, in ``[0, W)``.
        track_ids: ``A`` track ids.
        num_steps: ``W``.
        columns: Name -> (``[R]`` or ``[R, C]`` values, dtype of the result); values are cast
            on assignment (a float64 column into float32 rounds once).
        where: File and scenario, for the message.
        step_name: The reader's word for a step.
        cell_name: What one row stands for in the message (default ``step_name``).

    Returns:
        ``valid [A, W]`` bool and name -> ``[A, W]`` or ``[A, W, C]`` of its dtype, zero where
        a track has no row.

    Raises:
        DuplicateIdError: Two rows share a (track, step); names the track, the step and the
            number of rows.
    """
    num_tracks = len(track_ids)
    cell = track_of_row * num_steps + step_of_row
    counts = np.bincount(cell, minlength=num_tracks * num_steps)
    if counts.max() > 1:
        dup = int(np.argmax(counts > 1))
        raise DuplicateIdError(f"{where}: track {track_ids[dup // num_steps]} has "
                               f"{int(counts[dup])} rows at {step_name} {dup % num_steps}, "
                               f"expected one row per (track, {cell_name or step_name})")
    valid = np.zeros(num_tracks * num_steps, np.bool_)
    valid[cell] = True
    out = {}
    for name, (values, dtype) in columns.items():
        flat = np.zeros((num_tracks * num_steps, *values.shape[1:]), dtype)
        flat[cell] = values
        out[name] = flat.reshape(num_tracks, num_steps, *values.shape[1:])
    return valid.reshape(num_tracks, num_steps), out


def track_codes(code_of_row: np.ndarray, track_of_row: np.ndarray, names: list[str],
                track_ids: list[str], column: str, where: str, allowed: Collection[str],
                ) -> np.ndarray:
    """The one value a per-track column (such as the object type) holds for each track.

    Args:
        code_of_row: ``[R]`` index into ``names`` per row (see :func:`encode_column`).
        track_of_row: ``[R]`` track index per row, every track present.
        names: The column's distinct values.
        track_ids: ``A`` track ids.
        column: The column's name, for the message.
        where: File and scenario, for the message.
        allowed: The values the format allows.

    Returns:
        ``[A]`` int64 index into ``names`` per track.

    Raises:
        InvalidValueError: A track holds two values, or a value not in ``allowed``.
    """
    code_of_track = code_of_row[first_rows(track_of_row, len(track_ids))]
    mixed = code_of_row != code_of_track[track_of_row]
    if mixed.any():
        row = int(np.argmax(mixed))
        raise InvalidValueError(f"{where}: track {track_ids[track_of_row[row]]} has {column} "
                                f"{names[code_of_track[track_of_row[row]]]!r} and "
                                f"{names[code_of_row[row]]!r}, expected one per track")
    for code, name in enumerate(names):
        if name not in allowed:
            track = track_ids[int(np.argmax(code_of_track == code))]
            raise InvalidValueError(f"{where}: track {track} has {column} {name!r}, expected "
                                    f"one of {sorted(allowed)}")
    return code_of_track


def check_focal_window(valid: np.ndarray, focal: int, track_id: str, history_steps: int,
                       future_steps: int, where: str, focal_name: str = "focal track",
                       step_name: str = "step", with_future: bool = True) -> None:
    """Refuse a focal track without a row at the last history step or at any future step.

    Args:
        valid: ``[A, W]`` bool, ``W >= history_steps + future_steps``.
        focal: Index of the focal track.
        track_id: Its id.
        history_steps: M; step ``M - 1`` must be valid.
        future_steps: T; steps ``M .. M + T - 1`` must be valid (if ``with_future``).
        where: File and scenario, for the message.
        focal_name: How the message names the focal track (``"focal (AGENT) track"``).
        step_name: The reader's word for a step.
        with_future: Check the future too (False for a split without ground truth).

    Raises:
        TrackTooShortError: A required step has no row.
    """
    if not valid[focal, history_steps - 1]:
        raise TrackTooShortError(f"{where}: {focal_name} {track_id} has no row at the last "
                                 f"history {step_name} {history_steps - 1}, expected one")
    missing = np.flatnonzero(~valid[focal, history_steps:history_steps + future_steps])
    if with_future and len(missing):
        raise TrackTooShortError(f"{where}: {focal_name} {track_id} lacks {len(missing)} of its "
                                 f"{future_steps} future steps (first: {step_name} "
                                 f"{history_steps + int(missing[0])}), expected every future "
                                 "step")
