"""The straight-road generator: what a window observes never reads its future."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teachers.data.sources.synthetic import straight_road_scenario


@pytest.mark.parametrize(("speed", "heading"), [(10.0, 0.0), (4.0, math.pi / 3), (0.0, -2.0)])
def test_velocity_is_the_generators_own(speed: float, heading: float) -> None:
    sc = straight_road_scenario("s", seed=1, speed_mps=speed, heading_rad=heading)
    direction = np.array([math.cos(heading), math.sin(heading)])
    for a in range(sc.num_agents):
        np.testing.assert_allclose(sc.velocity_mps[a], np.tile((speed + a) * direction,
                                                              (sc.num_steps, 1)), atol=1e-5)

