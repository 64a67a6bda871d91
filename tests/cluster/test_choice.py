"""Choosing an aggregation on val: mAP on WOMD, brier-minFDE6 elsewhere."""

from __future__ import annotations

import pytest

from teachers.cluster.choice import AggregationChoice, choose_aggregation
from teachers.errors import MetricInputError

WOMD = {"kmeans": {"min_fde_6": 1.0, "brier_min_fde_6": 1.5, "womd_map": 0.40},
        "nms": {"min_fde_6": 1.2, "brier_min_fde_6": 1.8, "womd_map": 0.45}}
NGSIM = {"kmeans": {"min_fde_6": 1.0, "brier_min_fde_6": 1.5},
         "nms": {"min_fde_6": 0.9, "brier_min_fde_6": 1.6}}

CASES = [
    # NMS has the worse minFDE6 and brier-minFDE6 but the better mAP: on WOMD it wins.
    pytest.param(WOMD, AggregationChoice("nms", "womd_map", 0.45, True), id="womd-by-map"),
    pytest.param(NGSIM, AggregationChoice("kmeans", "brier_min_fde_6", 1.5, False),
                 id="elsewhere-by-brier"),
    pytest.param({"a": {"womd_map": 0.3, "brier_min_fde_6": 2.0},
                  "b": {"womd_map": 0.3, "brier_min_fde_6": 1.0}},
                 AggregationChoice("a", "womd_map", 0.3, True), id="tie-first-row"),
    # One row without mAP: the rows are not all WOMD-scored, so brier decides.
    pytest.param({"a": {"womd_map": 0.9, "brier_min_fde_6": 2.0},
                  "b": {"brier_min_fde_6": 1.0}},
                 AggregationChoice("b", "brier_min_fde_6", 1.0, False), id="mixed-by-brier"),
]


@pytest.mark.parametrize("rows, expected", CASES)
def test_choice(rows: dict, expected: AggregationChoice) -> None:
    assert choose_aggregation(rows) == expected


@pytest.mark.parametrize("rows", [{}, {"a": {"min_fde_6": 1.0}}], ids=["empty", "no-metric"])
def test_nothing_to_choose_by_raises(rows: dict) -> None:
    with pytest.raises(MetricInputError):
        choose_aggregation(rows)
