"""bench/summarize_calibration.py: grouping by variant and the paired test over seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.summarize_calibration import main, paired_p, render


def _report() -> dict:
    row = {"min_fde_1": 2.0, "min_fde_6": 0.5}
    return {"shards": "test", "calibration": {"shards": "val"}, "rows": {
        "constant velocity": {"min_fde_1": 3.0},
        "a-s0": {**row, "brier_min_fde_6": 1.0, "brier_min_fde_6_cal": 0.9,
                 "score_temperature": 0.5},
        "a-s1": {**row, "brier_min_fde_6": 1.2, "brier_min_fde_6_cal": 1.0,
                 "score_temperature": 0.3},
    }}


def test_paired_p_hand_case():
    # differences -0.1 and -0.2: t = -0.15 / (0.0707 / sqrt 2) = -3 on 1 degree of freedom,
    # p = 1 - 2 atan(3) / pi = 0.2048
    assert paired_p([1.0, 1.2], [0.9, 1.0]) == pytest.approx(0.2048, abs=1e-4)
    assert paired_p([1.0], [0.9]) != paired_p([1.0], [0.9])  # NaN: one seed, no test


def test_render_groups_seeds_and_lists_other_rows():
    text = render(_report(), "x")
    line = next(ln for ln in text.splitlines() if ln.startswith("| a |"))
    # mean raw 1.1, mean cal 0.95, change -0.150, margins 0.6 and 0.45, temperature 0.4
    assert line.startswith("| a | 2 | 0.500 ± 0.000 | 1.100 ± 0.141 | 0.950 ± 0.071 | -0.150 "
                           "| p = 0.205 | 0.600 ± 0.141 | 0.450 ± 0.071 | 0.400 ± 0.141 |")
    assert "| constant velocity | 3.000 |  |  |  |  |" in text


def test_a_report_without_temperatures_is_refused(tmp_path: Path):
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps({"rows": {"a-s0": {"min_fde_6": 1.0}}}))
    with pytest.raises(SystemExit, match="score_temperature"):
        main([str(path)])
