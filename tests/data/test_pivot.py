"""teachers.data.sources.pivot on small hand-built track tables."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.sources.pivot import (
    check_finite,
    check_focal_window,
    encode_column,
    first_rows,
    num_steps_of,
    pivot_rows,
    track_codes,
)
from teachers.errors import DuplicateIdError, InvalidValueError, TrackTooShortError

WHERE = "f.csv: scenario 7"

# Rows out of order; track "b" has no row at step 1 (a missing step).
#   row:   0    1    2    3    4
TRACKS = ["b", "a", "b", "a", "a"]
STEPS = [2, 1, 0, 0, 2]
X = [12.0, 1.0, 10.0, 0.0, 2.0]


def table() -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    ids, track_of_row = encode_column(pa.array(TRACKS))
    return ids, track_of_row, np.array(STEPS, np.int64), np.array(X)


def test_encode_column_keeps_first_appearance_order() -> None:
    ids, codes = encode_column(pa.array(TRACKS))
    assert ids == ["b", "a"]
    assert codes.dtype == np.int64 and codes.tolist() == [0, 1, 0, 1, 1]
    assert first_rows(codes, 2).tolist() == [0, 1]


@pytest.mark.parametrize(
    ("entries", "indices", "expected_ids", "expected_codes"),
    [
        (["b", "a"], [0, 1, 0, 1, 1], ["b", "a"], [0, 1, 0, 1, 1]),  # a writer's dictionary
        (["a", "b"], [1, 0, 1, 0, 0], ["b", "a"], [0, 1, 0, 1, 1]),  # sorted, not first use
        (["z", "a", "b"], [2, 1, 2, 1, 1], ["b", "a"], [0, 1, 0, 1, 1]),  # an unused entry
        (["a", "b", "a"], [1, 2, 1, 0, 0], ["b", "a"], [0, 1, 0, 1, 1]),  # "a" twice
        (["a"], [], [], []),
    ],
    ids=["in-order", "sorted", "unused-entry", "duplicate-entry", "no-rows"],
)
def test_encode_column_of_a_dictionary_array(entries: list[str], indices: list[int],
                                              expected_ids: list[str],
                                              expected_codes: list[int]) -> None:
    column = pa.DictionaryArray.from_arrays(pa.array(indices, pa.int32()), pa.array(entries))
    ids, codes = encode_column(column)
    assert ids == expected_ids
    assert codes.dtype == np.int64 and codes.tolist() == expected_codes


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.sampled_from(["a", "b", "c", "d", "AV", "1"]), max_size=30),
       extra=st.lists(st.sampled_from(["a", "x", "y"]), max_size=3), seed=st.integers(0, 99))
def test_encode_column_of_any_dictionary_equals_hashing_the_values(
        values: list[str], extra: list[str], seed: int) -> None:
    # The dictionary fast path (AV2 string columns read from Parquet as dictionaries) against
    # pc.dictionary_encode of the plain strings: any entry order, unused and repeated entries.
    rng = np.random.default_rng(seed)
    entries = [*sorted(set(values)), *extra]
    entries = [entries[i] for i in rng.permutation(len(entries))] if entries else ["unused"]
    where = {v: i for i, v in enumerate(entries)}  # the last position of a repeated entry
    column = pa.DictionaryArray.from_arrays(pa.array([where[v] for v in values], pa.int32()),
                                            pa.array(entries))
    ids, codes = encode_column(column)
    want_ids, want_codes = encode_column(pa.array(values, pa.string()))
    assert ids == want_ids and codes.tolist() == want_codes.tolist()
    assert [ids[c] for c in codes.tolist()] == values


def test_pivot_of_out_of_order_rows_with_a_missing_step() -> None:
    ids, track_of_row, step_of_row, x = table()
    xy = np.stack([x, -x], axis=1)
    valid, out = pivot_rows(track_of_row, step_of_row, ids, 3,
                            {"xy": (xy, np.float64), "x32": (x, np.float32)}, WHERE)
    assert valid.tolist() == [[True, False, True], [True, True, True]]
    assert out["xy"].shape == (2, 3, 2) and out["xy"].dtype == np.float64
    np.testing.assert_array_equal(out["xy"][..., 0], [[10.0, 0.0, 12.0], [0.0, 1.0, 2.0]])
    np.testing.assert_array_equal(out["xy"][..., 1], [[-10.0, 0.0, -12.0], [0.0, -1.0, -2.0]])
    assert out["x32"].dtype == np.float32 and out["x32"].shape == (2, 3)


def test_pivot_casts_float64_to_float32_once() -> None:
    value = np.array([0.1])
    _, out = pivot_rows(np.zeros(1, np.int64), np.zeros(1, np.int64), ["t"], 1,
                        {"v": (value, np.float32)}, WHERE)
    assert out["v"][0, 0] == np.float32(0.1)


@pytest.mark.parametrize(("step_name", "cell_name", "needles"), [
    ("step", "10 Hz step", ["track a", "2 rows at step 1", "(track, 10 Hz step)"]),
    ("timestep", None, ["track a", "2 rows at timestep 1", "(track, timestep)"]),
], ids=["av1-words", "av2-words"])
def test_duplicate_row_names_file_track_and_step(step_name: str, cell_name: str | None,
                                                 needles: list[str]) -> None:
    ids, track_of_row, step_of_row, x = table()
    with pytest.raises(DuplicateIdError) as info:
        pivot_rows(np.append(track_of_row, 1), np.append(step_of_row, 1), ids, 3,
                   {"x": (np.append(x, 9.0), np.float64)}, WHERE, step_name, cell_name)
    for needle in [WHERE, *needles]:
        assert needle in str(info.value)


@pytest.mark.parametrize(("steps", "error", "needles"), [
    ([2, 1, 0, 0, 2], None, []),
    ([2, 1, 0, -3, 2], InvalidValueError, ["track a", "timestep -3", ">= 0"]),
], ids=["in-range", "negative"])
def test_num_steps_of(steps: list[int], error: type[Exception] | None,
                      needles: list[str]) -> None:
    ids, track_of_row, _, _ = table()
    step_of_row = np.array(steps, np.int64)
    if error is None:
        assert num_steps_of(step_of_row, track_of_row, ids, WHERE, "timestep") == 3
        return
    with pytest.raises(error) as info:
        num_steps_of(step_of_row, track_of_row, ids, WHERE, "timestep")
    for needle in [WHERE, *needles]:
        assert needle in str(info.value)


def test_check_finite_names_column_track_and_row() -> None:
    ids, track_of_row, _, x = table()
    check_finite({"X": x}, track_of_row, ids, WHERE, lambda row: f"in data row {row + 1}")
    x[2] = np.inf
    with pytest.raises(InvalidValueError, match=r"f.csv: scenario 7: track b has X=inf in data "
                                                r"row 3, expected a finite number"):
        check_finite({"X": x}, track_of_row, ids, WHERE, lambda row: f"in data row {row + 1}")


@pytest.mark.parametrize(("types", "error", "needles"), [
    (["car", "bus", "car", "bus", "bus"], None, []),
    (["car", "bus", "car", "car", "bus"], InvalidValueError, ["track a", "'bus' and 'car'",
                                                              "one per track"]),
    (["car", "ufo", "car", "ufo", "ufo"], InvalidValueError, ["track a", "'ufo'", "one of"]),
], ids=["one-per-track", "mixed", "unknown"])
def test_track_codes(types: list[str], error: type[Exception] | None,
                     needles: list[str]) -> None:
    ids, track_of_row, _, _ = table()
    names, code_of_row = encode_column(pa.array(types))
    if error is None:
        codes = track_codes(code_of_row, track_of_row, names, ids, "type", WHERE, {"car", "bus"})
        assert [names[c] for c in codes] == ["car", "bus"]
        return
    with pytest.raises(error) as info:
        track_codes(code_of_row, track_of_row, names, ids, "type", WHERE, {"car", "bus"})
    for needle in [WHERE, "has type", *needles]:
        assert needle in str(info.value)


# valid of one focal track over M = 2 history and T = 2 future steps.
FOCAL_CASES: list[tuple[str, list[bool], bool, list[str] | None]] = [
    ("complete", [True, True, True, True], True, None),
    ("first-history-step-missing", [False, True, True, True], True, None),
    ("last-history-step-missing", [True, False, True, True], True,
     ["focal track 42", "last history timestep 1"]),
    ("future-gap", [True, True, True, False], True,
     ["focal track 42", "1 of its 2 future steps", "first: timestep 3"]),
    ("future-gap-without-future", [True, True, False, False], False, None),
]


@pytest.mark.parametrize(("row", "with_future", "needles"), [c[1:] for c in FOCAL_CASES],
                         ids=[c[0] for c in FOCAL_CASES])
def test_check_focal_window(row: list[bool], with_future: bool,
                            needles: list[str] | None) -> None:
    valid = np.array([[False] * 4, row])
    args: dict[str, Any] = {"step_name": "timestep", "with_future": with_future}
    if needles is None:
        check_focal_window(valid, 1, "42", 2, 2, WHERE, **args)
        return
    with pytest.raises(TrackTooShortError) as info:
        check_focal_window(valid, 1, "42", 2, 2, WHERE, **args)
    for needle in [WHERE, *needles]:
        assert needle in str(info.value)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 5), st.integers(1, 8), st.data())
def test_pivot_is_invariant_to_row_order(num_tracks: int, num_steps: int, data: Any) -> None:
    cells = data.draw(st.lists(st.integers(0, num_tracks * num_steps - 1), min_size=1,
                               unique=True))
    cells = np.array(cells, np.int64)
    order = np.array(data.draw(st.permutations(range(len(cells)))), np.int64)
    values = np.arange(len(cells), dtype=np.float64) + 0.5
    ids = [f"t{i}" for i in range(num_tracks)]

    def pivot(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        valid, out = pivot_rows(cells[rows] // num_steps, cells[rows] % num_steps, ids,
                                num_steps, {"v": (values[rows], np.float64)}, WHERE)
        return valid, out["v"]

    valid, v = pivot(np.arange(len(cells)))
    shuffled_valid, shuffled_v = pivot(order)
    np.testing.assert_array_equal(valid, shuffled_valid)
    np.testing.assert_array_equal(v, shuffled_v)
    assert int(valid.sum()) == len(cells)
    np.testing.assert_array_equal(v.reshape(-1)[cells], values)
