"""The report on WOMD: the official metrics' table (only where ``metrics.json`` has them) and
features that fit WOMD's 11 history steps without a student."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.features import FeatureConfig
from teachers.report.inputs import features_without_student
from teachers.report.page import womd_table

ROWS = {
    "constant velocity": {"min_fde_6": 9.0},
    "m00": {"min_fde_6": 2.0, "womd_map": 0.30, "womd_soft_map": 0.32, "womd_mr": 0.40,
            "womd_map@3s": 0.50, "womd_mr@3s": 0.20, "womd_map@8s": 0.10},
    "teachers-kmeans": {"min_fde_6": 1.8, "womd_map": 0.25, "womd_soft_map": 0.35,
                        "womd_mr": 0.30, "womd_map@3s": 0.40, "womd_map@8s": 0.20},
}
NAMES = list(ROWS)
ROLES = ["baseline", "member", "teachers"]


def _cells(html: str) -> list[list[str]]:
    return [re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", row)
            for row in re.findall(r"<tr[^>]*>(.*?)</tr>", html)]


def test_no_womd_metrics_no_table() -> None:
    assert womd_table({"a": {"min_fde_6": 1.0}}, ["a"], ["member"]) == ""


def test_columns_rows_and_best_by_direction() -> None:
    html = womd_table(ROWS, NAMES, ROLES)
    header, *body = _cells(html)
    # Columns only for the metrics some row has: overall, then by horizon.
    assert header == ["model", "soft mAP", "mAP", "MR (WOMD)", "mAP @3s", "MR (WOMD) @3s",
                      "mAP @8s"]
    # The baseline has no WOMD metric, so no row; missing values are blank.
    assert [row[0] for row in body] == ["m00", "teachers-kmeans"]
    assert body[1][5] == ""
    # Bold: the higher mAP (m00 overall, teachers at 8 s), the lower miss rate.
    bold = re.findall(r'<td class="best">(.*?)</td>', html)
    assert bold == ["0.300", "0.500", "0.200",  # m00: mAP, mAP@3s, MR@3s
                    "0.350", "0.300", "0.200"]  # teachers: soft mAP, MR, mAP@8s
    assert '<tr class="teachers">' in html


def _scenarios(history: int, future: int) -> list:
    return [dataclasses.replace(straight_road_scenario(
        f"s/{i}", num_agents=2, num_steps=history + future, history_steps=history,
        future_steps=future, seed=i), dataset="womd") for i in range(2)]


def test_features_without_student(tmp_path: Path) -> None:
    # Inputs the defaults fit keep exactly the defaults (the same report as before).
    assert features_without_student(_scenarios(25, 40), None, None) == FeatureConfig()
    womd = _scenarios(11, 80)
    got = features_without_student(womd, None, None)
    assert (got.history_steps, got.future_steps) == (11, 30)
    # The targets' horizon where no predictions are given.
    targets = tmp_path / "targets"
    targets.mkdir()
    (targets / "manifest.json").write_text(json.dumps({"shards": [],
                                                       "config": {"future_steps": 80}}))
    got = features_without_student(womd, None, targets)
    assert (got.history_steps, got.future_steps) == (11, 80)


def test_overlap_rate_columns_only_where_a_row_has_it() -> None:
    rows = {name: dict(row) for name, row in ROWS.items()}
    rows["m00"].update({"womd_overlap_rate": 0.10, "womd_overlap_rate@3s": 0.05})
    rows["teachers-kmeans"].update({"womd_overlap_rate": 0.20, "womd_overlap_rate@3s": 0.02})
    header, *body = _cells(womd_table(rows, NAMES, ROLES))
    assert header == ["model", "soft mAP", "mAP", "MR (WOMD)", "overlap rate", "mAP @3s",
                      "MR (WOMD) @3s", "overlap rate @3s", "mAP @8s"]
    assert [row[4] for row in body] == ["0.100", "0.200"]
    # lower overlap is better: m00's overall, the teachers' at 3 s
    bold = re.findall(r'<td class="best">(.*?)</td>', womd_table(rows, NAMES, ROLES))
    assert bold == ["0.300", "0.100", "0.500", "0.200",  # m00: mAP, overlap, mAP@3s, MR@3s
                    "0.350", "0.300", "0.020",  # teachers: soft mAP, MR, overlap@3s,
                    "0.200"]  # and mAP@8s
