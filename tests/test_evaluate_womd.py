"""``teachers evaluate``'s official Waymo Open Motion metrics (:func:`womd_official_metrics`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.scenario import Scenario
from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.evaluate import HORIZON_COLUMNS, constant_velocity_on, womd_official_metrics
from teachers.metrics.names import (
    WOMD_MAP,
    WOMD_MISS_RATE,
    WOMD_OVERLAP_RATE,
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


# ----------------------------------------------------------------------------- overlap rate

STEPS = 91  # 11 history steps (the current one is step 10), 80 future ones
SPEED_MPS = 10.0
#: Every box of the hand-worked cases: 4 m long, 2 m wide.
LENGTH_M, WIDTH_M = 4.0, 2.0


def _two_cars(other_xy_m: tuple[float, float], other_heading_rad: float,
              other_valid_steps: slice = slice(None), boxes: bool = True) -> Scenario:
    """A WOMD scenario: the focal car drives along +x at 10 m/s through (0, 0) at the current
    step (so its frame is the source frame), another stands still at ``other_xy_m``."""
    t_s = np.arange(STEPS) * 0.1
    xy = np.zeros((2, STEPS, 2))
    xy[0, :, 0] = SPEED_MPS * (t_s - 1.0)
    xy[1] = other_xy_m
    heading = np.array([np.zeros(STEPS), np.full(STEPS, other_heading_rad)], np.float32)
    velocity = np.zeros((2, STEPS, 2), np.float32)
    velocity[0, :, 0] = SPEED_MPS
    valid = np.ones((2, STEPS), bool)
    valid[1] = False
    valid[1, other_valid_steps] = True
    xy[~valid], heading[~valid] = 0.0, 0.0
    length = np.where(valid, LENGTH_M, 0.0).astype(np.float32) if boxes else None
    width = np.where(valid, WIDTH_M, 0.0).astype(np.float32) if boxes else None
    return Scenario(
        scenario_id="case/focal", dataset="womd", source_file="<hand-worked>", source_ids={},
        sample_rate_hz=10.0, history_steps=11, future_steps=80, track_ids=["focal", "other"],
        object_types=["vehicle", "vehicle"], xy_m=xy, heading_rad=heading,
        velocity_mps=velocity, valid=valid, focal_index=0, length_m=length, width_m=width)


def _overlap_rates(scenarios: list[Scenario], pred: np.ndarray | None = None,
                   probs: np.ndarray | None = None) -> dict[str, float]:
    store = build_feature_store(scenarios, FEATURES)
    if pred is None:  # the ground truth itself: the focal car's path
        pred = store.arrays["future_xy_m"][:, None].astype(np.float64)
    probs = np.ones(pred.shape[:2]) if probs is None else probs
    got = womd_official_metrics(pred, probs, store, scenarios)
    return {key: value for key, value in got.items() if key.startswith(WOMD_OVERLAP_RATE)}


#: (the other car: centre, heading, steps it is valid at; overlap at 3 s, 5 s, 8 s). The focal
#: car's box spans x in [10 t - 2, 10 t + 2], y in [-1, 1] at t s after the current time.
OVERLAP_CASES = [
    # across the road at x = 20: x in [19, 21], y in [-2, 2]; the focal car is there at 2 s
    pytest.param((20.0, 0.0), np.pi / 2, slice(None), (1.0, 1.0, 1.0), id="crossing-at-2s"),
    # at x = 40 (x in [39, 41]): reached at 4 s (x in [38, 42]); at 3 s it spans [28, 32]
    pytest.param((40.0, 0.0), np.pi / 2, slice(None), (0.0, 1.0, 1.0), id="crossing-at-4s"),
    # in the next lane, y in [1, 3]: the long sides touch, no area in common
    pytest.param((20.0, 2.0), 0.0, slice(None), (0.0, 0.0, 0.0), id="touching-side-by-side"),
    # 10 cm closer, y in [0.9, 2.9]: a 0.1 m strip in common
    pytest.param((20.0, 1.9), 0.0, slice(None), (1.0, 1.0, 1.0), id="overlapping-by-10cm"),
    # end to end at 8 s: the focal car's front at x = 82, the other's back at 82
    pytest.param((84.0, 0.0), 0.0, slice(None), (0.0, 0.0, 0.0), id="touching-nose-to-tail"),
    pytest.param((83.9, 0.0), 0.0, slice(None), (0.0, 0.0, 1.0), id="nose-in-tail-at-8s"),
    pytest.param((0.0, 50.0), 0.0, slice(None), (0.0, 0.0, 0.0), id="far-apart"),
    # only objects valid at the current step count, and only at steps where they are valid
    pytest.param((20.0, 0.0), np.pi / 2, slice(11, None), (0.0, 0.0, 0.0),
                 id="not-valid-at-the-current-step"),
    pytest.param((20.0, 0.0), np.pi / 2, slice(0, 11), (0.0, 0.0, 0.0),
                 id="gone-after-the-current-step"),
]


@pytest.mark.parametrize(("other_xy_m", "other_heading_rad", "other_valid", "want"),
                         OVERLAP_CASES)
def test_overlap_rate_of_hand_worked_cases(other_xy_m: tuple[float, float],
                                           other_heading_rad: float, other_valid: slice,
                                           want: tuple[float, float, float]) -> None:
    got = _overlap_rates([_two_cars(other_xy_m, other_heading_rad, other_valid)])
    for label, value in zip(("3s", "5s", "8s"), want, strict=True):
        assert got[womd_key(WOMD_OVERLAP_RATE, label)] == value, label
        assert got[womd_key(WOMD_OVERLAP_RATE, label, "vehicle")] == value, label
    assert got[WOMD_OVERLAP_RATE] == pytest.approx(np.mean(want))


@pytest.mark.parametrize(("probs", "want"), [
    pytest.param((0.7, 0.3), 1.0, id="the-crossing-mode-is-the-most-confident"),
    pytest.param((0.3, 0.7), 0.0, id="the-crossing-mode-is-not"),
])
def test_only_the_most_confident_mode_counts(probs: tuple[float, float], want: float) -> None:
    scenarios = [_two_cars((20.0, 0.0), np.pi / 2)]
    path = build_feature_store(scenarios, FEATURES).arrays["future_xy_m"].astype(np.float64)
    pred = np.stack([path, path + np.array([0.0, 10.0])], axis=1)  # the second clears it
    got = _overlap_rates(scenarios, pred, np.array([probs]))
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s")] == want


def test_overlap_rate_is_the_share_of_objects_per_type() -> None:
    crossing = _two_cars((20.0, 0.0), np.pi / 2)
    clear = dataclasses.replace(_two_cars((0.0, 50.0), 0.0), scenario_id="case/clear")
    walker = dataclasses.replace(_two_cars((20.0, 0.0), np.pi / 2), scenario_id="case/walker",
                                 object_types=["pedestrian", "vehicle"])
    got = _overlap_rates([crossing, clear, walker])
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s", "vehicle")] == 0.5
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s", "pedestrian")] == 1.0
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s")] == 0.75  # the mean over the types present


def test_no_overlap_rate_without_boxes() -> None:
    with_boxes = _two_cars((20.0, 0.0), np.pi / 2)
    without = dataclasses.replace(_two_cars((0.0, 50.0), 0.0, boxes=False),
                                  scenario_id="case/old")
    assert _overlap_rates([without]) == {}
    # one scenario without boxes (an old shard) takes the metric away, not to 0
    assert _overlap_rates([with_boxes, without]) == {}
    store = build_feature_store([without], FEATURES)
    pred = store.arrays["future_xy_m"][:, None]
    assert womd_key(WOMD_MAP, "3s") in womd_official_metrics(pred, np.ones((1, 1)), store,
                                                             [without])


def test_the_womd_sample_gives_a_finite_overlap_rate(shared_data: Path, tmp_path: Path) -> None:
    # import (the CLI) -> constant velocity -> the official metrics evaluate reports
    shards = tmp_path / "womd"
    result = CliRunner().invoke(cli, ["data", "import", "womd", str(shared_data / "womd-sample"),
                                      "--out", str(shards)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    scenarios = load_scenarios(shards)
    assert len(scenarios) == 3 and all(sc.has_boxes for sc in scenarios)
    store = build_feature_store(scenarios, FEATURES)
    pred = constant_velocity_on(scenarios, store)
    got = womd_official_metrics(pred, np.ones(pred.shape[:2]), store, scenarios)
    for label in ("3s", "5s", "8s"):
        value = got[womd_key(WOMD_OVERLAP_RATE, label)]
        assert np.isfinite(value) and 0.0 <= value <= 1.0
    # the sample's focal pedestrian walks beside another, boxes overlapping: constant velocity
    # keeps it there; the two vehicles' straight lines hit nobody
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s", "pedestrian")] == 1.0
    assert got[womd_key(WOMD_OVERLAP_RATE, "3s", "vehicle")] == 0.0
    assert got[WOMD_OVERLAP_RATE] == 0.5
    # ... and so does the recorded future itself: the overlap is in the record
    future = store.arrays["future_xy_m"][:, None].astype(np.float64)
    recorded = womd_official_metrics(future, np.ones((3, 1)), store, scenarios)
    assert recorded[womd_key(WOMD_OVERLAP_RATE, "3s", "pedestrian")] == 1.0
    assert recorded[womd_key(WOMD_OVERLAP_RATE, "8s", "vehicle")] == 0.0
