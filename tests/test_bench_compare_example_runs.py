"""bench/compare_example_runs.py: val metrics of example runs, Welch's test, named errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.compare_example_runs import compare, main, val_metrics
from teachers.errors import InvalidValueError


def _run(root: Path, name: str, fde1: float, fde6: float = 1.0) -> Path:
    run = root / name
    run.mkdir()
    val = {"min_fde_1": fde1, "min_ade_1": fde1 / 2, "min_fde_6": fde6, "min_ade_6": fde6 / 2,
           "mr_6": 0.1, "brier_min_fde_6": fde6 + 0.5}
    # test holds nonsense: the comparison must not read it
    (run / "result.json").write_text(json.dumps({"val": val, "test": {"min_fde_1": -1.0}}))
    return run


def test_welch_hand_case(tmp_path: Path) -> None:
    # minFDE1 [1, 2, 3] against [4, 5, 6]: means 2 and 5, sd 1 each; t = -3 / sqrt(2/3)
    # = -3.674 on 4 degrees of freedom, two-sided p = 0.0213
    new = [_run(tmp_path, f"n{i}", v) for i, v in enumerate([1.0, 2.0, 3.0])]
    ref = [_run(tmp_path, f"r{i}", v) for i, v in enumerate([4.0, 5.0, 6.0])]
    rows = {r["metric"]: r for r in compare(new, ref)}
    assert rows["min_fde_1"]["diff"] == pytest.approx(-3.0)
    assert rows["min_fde_1"]["p"] == pytest.approx(0.0213, abs=1e-4)
    assert rows["min_fde_1"]["verdict"] == "better"
    assert rows["min_fde_6"]["verdict"] == "within noise"  # no spread, no difference
    assert compare(ref, new)[0]["verdict"] == "worse"


def test_prints_a_row_per_metric(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    new = [_run(tmp_path, f"n{i}", v) for i, v in enumerate([1.0, 1.1])]
    ref = [_run(tmp_path, f"r{i}", v) for i, v in enumerate([2.0, 2.2])]
    main(["--new", *map(str, new), "--ref", *map(str, ref)])
    out = capsys.readouterr().out
    assert "| min_fde_1 | 1.050 ± 0.071 (n=2) | 2.100 ± 0.141 (n=2) | -1.050 |" in out
    assert "-1.000" not in out  # nothing of test


def test_unfinished_run_is_named(tmp_path: Path) -> None:
    with pytest.raises(InvalidValueError, match="no result.json"):
        val_metrics(tmp_path)
    (tmp_path / "result.json").write_text(json.dumps({"test": {}}))
    with pytest.raises(InvalidValueError, match="no 'val'"):
        val_metrics(tmp_path)
