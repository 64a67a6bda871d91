"""Paired comparisons of evaluation rows: the best member, the tests, their table."""

from __future__ import annotations

import numpy as np
import pytest

from teachers.metrics.names import BRIER_MIN_FDE_6, MIN_FDE_1, MIN_FDE_6
from teachers.metrics.paired import PairedComparison, best_member, compare_rows, paired_markdown

BEST_CASES = [
    pytest.param({"a": ("brier_min_fde_6", 1.4), "b": ("brier_min_fde_6", 1.3)}, "b",
                 id="lowest-wins"),
    pytest.param({"a": ("brier_min_fde_6", 1.3), "b": ("brier_min_fde_6", 1.3)}, "a",
                 id="tie-first"),
    pytest.param({"a": ("brier_min_fde_6", 1.3), "b": ("min_fde_6", 1.0)}, None,
                 id="different-metrics"),
    pytest.param({"a": ("brier_min_fde_6", None), "b": ("brier_min_fde_6", 1.0)}, None,
                 id="missing-value"),
    pytest.param({"a": ("brier_min_fde_6", float("nan"))}, None, id="nan"),
    pytest.param({}, None, id="no-members"),
]


@pytest.mark.parametrize(("scores", "want"), BEST_CASES)
def test_best_member(scores: dict[str, tuple[str, float | None]], want: str | None) -> None:
    assert best_member(scores) == want


def _rows(student_shift: float) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 3.0, 200)
    return {
        "constant velocity": {MIN_FDE_1: base + 2.0},
        "m0": {MIN_FDE_1: base, MIN_FDE_6: base / 2, BRIER_MIN_FDE_6: base / 2 + 0.5},
        "student": {MIN_FDE_1: base, MIN_FDE_6: base / 2 + student_shift,
                    BRIER_MIN_FDE_6: base / 2 + 0.5 + student_shift},
    }


def test_compare_rows_finds_a_constant_gain_and_no_difference() -> None:
    out = compare_rows(_rows(-0.1), "constant velocity", ["m0", "student"], "m0", ["student"])
    got = {(c.row, c.against, c.metric): c for c in out}
    assert set(got) == {("m0", "constant velocity", MIN_FDE_1),
                        ("student", "constant velocity", MIN_FDE_1),
                        ("student", "m0", MIN_FDE_6), ("student", "m0", BRIER_MIN_FDE_6)}
    cv = got[("student", "constant velocity", MIN_FDE_1)]
    assert cv.difference_m == pytest.approx(-2.0) and cv.verdict == "better"
    gain = got[("student", "m0", MIN_FDE_6)]
    assert gain.difference_m == pytest.approx(-0.1) and gain.p < 0.001 and gain.windows == 200
    same = compare_rows(_rows(0.0), None, [], "m0", ["student"])
    assert all(c.verdict == "within noise" and c.p == 1.0 for c in same)


def test_noise_alone_is_within_noise_and_worse_is_worse() -> None:
    rows = _rows(0.0)
    rng = np.random.default_rng(1)
    rows["student"][MIN_FDE_6] = rows["m0"][MIN_FDE_6] + rng.normal(0, 0.5, 200)
    rows["student"][BRIER_MIN_FDE_6] = rows["m0"][BRIER_MIN_FDE_6] + 0.3
    out = {c.metric: c for c in compare_rows(rows, None, [], "m0", ["student"])}
    assert out[MIN_FDE_6].verdict == "within noise"
    assert out[BRIER_MIN_FDE_6].verdict == "worse"


def test_rows_without_errors_are_skipped_and_mismatched_windows_refused() -> None:
    rows = _rows(0.0)
    assert compare_rows(rows, None, [], None, ["student"]) == []
    assert compare_rows({"cv": {}, "m0": rows["m0"]}, "cv", ["m0"], None, []) == []
    rows["student"][MIN_FDE_6] = rows["student"][MIN_FDE_6][:10]
    with pytest.raises(ValueError, match="student has 10 windows"):
        compare_rows(rows, None, [], "m0", ["student"])


def test_markdown_table() -> None:
    c = PairedComparison("student", "m0", MIN_FDE_6, -0.0224, 0.0004, 327)
    text = paired_markdown([c], "; best member m0")
    assert "same 327 windows" in text and "best member m0" in text
    assert "| student | m0 | min_fde_6 | -0.022 | p < 0.001 | better |" in text
    assert paired_markdown([]) == ""


def test_students_are_tested_against_the_fan_when_it_is_given() -> None:
    rows = _rows(-0.1)
    rows["constant-velocity fan"] = {MIN_FDE_6: rows["m0"][MIN_FDE_6] + 3.0,
                                     BRIER_MIN_FDE_6: rows["m0"][BRIER_MIN_FDE_6] + 3.5}
    out = compare_rows(rows, None, [], None, ["student"], fan_row="constant-velocity fan")
    got = {(c.against, c.metric): c for c in out}
    assert set(got) == {("constant-velocity fan", MIN_FDE_6),
                        ("constant-velocity fan", BRIER_MIN_FDE_6)}
    # the student is 0.1 below m0 everywhere, m0 3.0 / 3.5 below the fan: -3.1 and -3.6
    assert got[("constant-velocity fan", MIN_FDE_6)].difference_m == pytest.approx(-3.1)
    assert got[("constant-velocity fan", BRIER_MIN_FDE_6)].difference_m == pytest.approx(-3.6)
    assert all(c.verdict == "better" for c in out)
    assert compare_rows(rows, None, [], None, ["student"]) == []  # no fan: no such test
