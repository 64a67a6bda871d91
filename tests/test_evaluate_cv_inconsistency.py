"""Constant velocity's temporal inconsistency (the trivial row of Fig. 4), hand-worked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from teachers.data.formats.scenario import Scenario
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.features import FeatureConfig
from teachers.evaluate import constant_velocity_inconsistency_curve

FEATURES = FeatureConfig(history_steps=20, future_steps=30, shift_steps=1)
T, RATE_HZ = 30, 10.0


def _exact(speed_mps: float, heading_rad: float, new_speed_mps: float | None = None,
           seed: int = 0) -> Scenario:
    """The focal agent on an exact straight line at ``speed_mps`` (no position noise).

    With ``new_speed_mps`` the velocity recorded at the first future step (the shifted
    window's last observed step at s = 1) is that speed instead, the positions unchanged.
    """
    sc = straight_road_scenario(f"cv/{seed}", num_agents=2, num_steps=55, history_steps=20,
                                future_steps=30, speed_mps=speed_mps, heading_rad=heading_rad,
                                seed=seed)
    direction = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    xy = sc.xy_m.copy()
    xy[0] = np.asarray((100.0, -50.0)) + (speed_mps * np.arange(55) * 0.1)[:, None] * direction
    vel = sc.velocity_mps.copy()
    vel[0] = speed_mps * direction
    if new_speed_mps is not None:
        vel[0, 20] = new_speed_mps * direction
    return dataclasses.replace(sc, xy_m=xy, velocity_mps=vel.astype(np.float32))


@pytest.mark.parametrize("heading_rad", [0.0, 0.7, -2.0])
def test_a_constant_speed_is_consistent(heading_rad: float) -> None:
    curve = constant_velocity_inconsistency_curve([_exact(10.0, heading_rad)], FEATURES, 3)
    assert sorted(curve) == [1, 2, 3]
    assert all(v == pytest.approx(0.0, abs=1e-5) for v in curve.values())


@pytest.mark.parametrize(("speed", "new_speed"), [(10.0, 12.0), (8.0, 5.0), (0.0, 1.0)])
def test_one_new_velocity_moves_the_forecast_by_hand(speed: float, new_speed: float) -> None:
    # s = 1: the shifted forecast starts one step on (where the old velocity put it) at the new
    # velocity, so its step t is off the original's step t + 1 by |dv| (t + 1) / rate; the
    # mean over the T - 1 overlapping steps is |dv| (T / 2) / rate
    sc = _exact(speed, 0.4, new_speed)
    curve = constant_velocity_inconsistency_curve([sc], FEATURES, 1)
    assert curve[1] == pytest.approx(abs(new_speed - speed) * (T / 2) / RATE_HZ, rel=1e-5)


def test_windows_without_a_shifted_window_are_skipped() -> None:
    # the focal agent unobserved at step 21, the last history step of the window shifted by 2
    sc = _exact(10.0, 0.0, 12.0)
    valid = sc.valid.copy()
    valid[0, 21] = False
    curve = constant_velocity_inconsistency_curve([dataclasses.replace(sc, valid=valid)],
                                                  FEATURES, 2)
    assert sorted(curve) == [1]
    assert curve[1] == pytest.approx(2.0 * (T / 2) / RATE_HZ, rel=1e-5)
