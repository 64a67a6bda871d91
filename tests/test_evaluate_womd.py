"""``teachers evaluate``'s official Waymo Open Motion metrics (:func:`womd_official_metrics`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.evaluate import HORIZON_COLUMNS, womd_official_metrics
from teachers.metrics.names import (
    WOMD_MAP,
    WOMD_MISS_RATE,
    WOMD_SOFT_MAP,
    womd_key,
)

FEATURES = FeatureConfig(history_steps=11, future_steps=80, shift_steps=0)


def _scenarios(dataset: str = "womd", count: int = 3) -> list:
    return [dataclasses.replace(
        straight_road_scenario(f"w/{i}", num_agents=2, num_steps=91, history_steps=11,
                               future_steps=80, speed_mps=4.0 + 3 * i, heading_rad=0.3 * i,
                               seed=i), dataset=dataset) for i in range(count)]


# (lateral offset of the one mode in the focal frame, metres; expected mAP = soft mAP; MR)
CASES = [
    pytest.param(0.0, 1.0, 0.0, id="perfect"),
    pytest.param(10.0, 0.0, 1.0, id="ten_metres_off"),
]


@pytest.mark.parametrize(("offset_m", "want_map", "want_mr"), CASES)
def test_official_metrics_of_one_mode(offset_m: float, want_map: float, want_mr: float) -> None:
    scenarios = _scenarios()
    store = build_feature_store(scenarios, FEATURES)
    pred = store.arrays["future_xy_m"][:, None].astype(np.float64) + np.array([0.0, offset_m])
    got = womd_official_metrics(pred, np.ones((len(scenarios), 1)), store, scenarios)
    for label in ("3s", "5s", "8s"):
        assert got[womd_key(WOMD_MAP, label)] == want_map
        assert got[womd_key(WOMD_SOFT_MAP, label)] == want_map
        assert got[womd_key(WOMD_MISS_RATE, label)] == want_mr
        assert got[womd_key(WOMD_MAP, label, "vehicle")] == want_map
    assert got[WOMD_MAP] == want_map
    assert got[WOMD_MISS_RATE] == want_mr
    assert {key.split("@")[0] for key in got if "@" in key} & set(HORIZON_COLUMNS) == {
        WOMD_MAP, WOMD_SOFT_MAP, WOMD_MISS_RATE}


def test_short_predictions_report_the_steps_they_reach() -> None:
    scenarios = _scenarios()
    store = build_feature_store(scenarios, FEATURES)
    pred = store.arrays["future_xy_m"][:, None, :50]
    got = womd_official_metrics(pred, np.ones((len(scenarios), 1)), store, scenarios)
    assert womd_key(WOMD_MAP, "5s") in got
    assert womd_key(WOMD_MAP, "8s") not in got


def test_nothing_for_other_datasets() -> None:
    scenarios = _scenarios("av2")
    store = build_feature_store(scenarios, FEATURES)
    pred = store.arrays["future_xy_m"][:, None]
    assert womd_official_metrics(pred, np.ones((len(scenarios), 1)), store, scenarios) == {}
