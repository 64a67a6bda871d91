"""The make-up of a split: sites, focal speeds, turns, junctions (hand-built windows)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teachers.data.sources.synthetic import straight_road_scenario
from teachers.report.makeup import (
    format_makeup,
    heading_change_rad,
    scenario_site,
    split_makeup,
)


@pytest.mark.parametrize(("start", "end", "expected"), [
    (0.0, 0.5, 0.5), (3.0, -3.0, 2 * math.pi - 6.0), (-0.1, 0.1, 0.2), (1.0, 1.0, 0.0),
])
def test_heading_change(start: float, end: float, expected: float) -> None:
    assert float(heading_change_rad(np.array(start), np.array(end))) == pytest.approx(expected)


def test_makeup_of_straight_windows() -> None:
    scenarios = [straight_road_scenario(f"s/{i}", num_agents=2, speed_mps=speed,
                                        heading_rad=0.3, seed=i)
                 for i, speed in enumerate([1.0, 5.0, 12.0])]
    makeup = split_makeup(scenarios)
    assert makeup.windows == 3
    assert makeup.site_shares == {scenarios[0].dataset: 1.0}
    assert makeup.median_focal_speed_mps == pytest.approx(5.0, rel=0.1)  # noisy positions
    assert makeup.slow_share == pytest.approx(1 / 3)
    assert makeup.turning_share == 0.0
    line = format_makeup(makeup, "split train")
    assert line.startswith("split train: 3 windows") and "median focal speed" in line


def test_site_of_each_source() -> None:
    sc = straight_road_scenario("s/0", num_agents=1, speed_mps=5.0, heading_rad=0.0, seed=0)
    assert scenario_site(sc) == sc.dataset
    sc.source_ids["group"] = "USA_US101-22"
    assert scenario_site(sc) == "USA_US101"


def test_makeup_of_nothing() -> None:
    makeup = split_makeup([])
    assert makeup.windows == 0 and math.isnan(makeup.median_focal_speed_mps)
    assert format_makeup(makeup, "x") == "x: no windows"
