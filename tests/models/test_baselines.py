"""The trivial forecasters: constant velocity and constant-turn-rate fans (hand-worked)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.evaluate import CV_FAN_ROW, CV_ROW, worse_than_baselines
from teachers.models.baselines import (
    FAN_GRID,
    TurnRateFan,
    best_mode_frequencies,
    constant_velocity_xy,
    start_state,
    turn_rate_arcs_xy,
    turn_rate_fan_xy,
)

from ..train.conftest import write_synthetic


@pytest.mark.parametrize(("velocity", "end"), [
    ((10.0, 0.0), (30.0, 0.0)),
    ((0.0, -2.0), (0.0, -6.0)),
    ((0.0, 0.0), (0.0, 0.0)),
], ids=["along-x", "down-y", "standing"])
def test_constant_velocity_table(velocity: tuple[float, float], end: tuple[float, float]) -> None:
    xy = constant_velocity_xy(np.zeros((1, 2)), np.array([velocity]), 30, 10.0)
    assert xy.shape == (1, 1, 30, 2)
    np.testing.assert_allclose(xy[0, 0, -1], end, atol=1e-12)
    np.testing.assert_allclose(xy[0, 0, 0], np.array(velocity) * 0.1, atol=1e-12)


def test_a_quarter_circle() -> None:
    # 10 m/s at pi/6 rad/s for 3 s turns 90 degrees on a circle of radius 60/pi m.
    xy = turn_rate_arcs_xy(np.array([[1.0, 2.0]]), np.array([[10.0, 0.0]]), 30, 10.0,
                           (1.0,), (math.pi / 6,))
    radius = 60.0 / math.pi
    np.testing.assert_allclose(xy[0, 0, -1], [1.0 + radius, 2.0 + radius], atol=1e-9)
    # every point on the circle around (1, 2 + r)
    dist = np.hypot(xy[0, 0, :, 0] - 1.0, xy[0, 0, :, 1] - 2.0 - radius)
    np.testing.assert_allclose(dist, radius, atol=1e-9)


def test_fan_modes_are_speed_major_and_scale_the_path() -> None:
    fan = TurnRateFan((0.5, 1.0), (-0.1, 0.0, 0.1))
    xy, probs = turn_rate_fan_xy(np.zeros((2, 2)), np.array([[8.0, 0.0], [0.0, 4.0]]), 20,
                                 10.0, fan)
    assert xy.shape == (2, 6, 20, 2) and probs.shape == (2, 6)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_allclose(xy[:, 1], 0.5 * xy[:, 4], atol=1e-12)  # same arc, half speed
    np.testing.assert_allclose(xy[0, 4, -1], [16.0, 0.0], atol=1e-12)  # the yaw-0 mode
    assert xy[0, 5, -1, 1] > 0 > xy[0, 3, -1, 1]  # positive yaw turns left


def test_every_fan_of_the_grid_has_six_modes() -> None:
    assert FAN_GRID and {fan.num_modes for fan in FAN_GRID} == {6}


@pytest.mark.parametrize(("fde", "expected"), [
    ([[1.0, 2.0], [3.0, 0.5], [0.1, 0.2]], [3 / 5, 2 / 5]),
    ([[1.0, 1.0, 1.0]], [2 / 4, 1 / 4, 1 / 4]),  # ties: the first mode
])
def test_best_mode_frequencies(fde: list[list[float]], expected: list[float]) -> None:
    np.testing.assert_allclose(best_mode_frequencies(np.array(fde)), expected)


def test_start_state_falls_back_to_the_last_step() -> None:
    history = np.array([[[0.0, 0.0], [1.0, 0.5]], [[0.0, 0.0], [1.0, 0.0]]])
    valid = np.ones((2, 2), bool)
    recorded = np.array([[0.0, 0.0], [3.0, 0.0]])
    out = start_state(history, valid, recorded, 10.0)
    np.testing.assert_allclose(out, [[10.0, 5.0], [3.0, 0.0]])


def test_rows_worse_than_the_baselines_are_named() -> None:
    rows = {CV_ROW: {"min_fde_1": 2.0}, CV_FAN_ROW: {"min_fde_6": 1.0},
            "model": {"min_fde_1": 2.5, "min_fde_6": 0.9}, "other": {"min_fde_1": 1.5}}
    text = worse_than_baselines(rows)
    assert ("Worse than constant velocity on min_fde_1 (2.000 m), so nothing learned there "
            "yet: model.") in text
    assert "min_fde_6" not in text
    assert worse_than_baselines({"model": {"min_fde_1": 2.5}}) == ""


def test_evaluate_baseline_chooses_the_fan_on_val(tmp_path: Path) -> None:
    val = write_synthetic(tmp_path / "val", 12, 1)
    test = write_synthetic(tmp_path / "test", 10, 2)
    out = tmp_path / "eval"
    result = CliRunner().invoke(cli, ["evaluate", "--baseline", "cv", "--baseline-val",
                                      str(val), "--shards", str(test), "--max-shift", "0",
                                      "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "metrics.json").read_text())
    assert set(report["rows"]) == {CV_ROW, CV_FAN_ROW}
    assert "min_fde_6" not in report["rows"][CV_ROW] and "min_fde_6" in report["rows"][CV_FAN_ROW]
    assert report["baseline"]["fan_chosen_on"] == "val"
    assert math.isclose(sum(report["baseline"]["fan_probs"]), 1.0)
    # the fan's six modes spread (its lateral part no larger); one mode has no spread
    fan = report["rows"][CV_FAN_ROW]
    assert 0 < fan["mode_spread_lateral_m"] <= fan["mode_spread_m"]
    assert "mode_spread_m" not in report["rows"][CV_ROW]
    assert "mode_spread_m" in (out / "metrics.md").read_text()
    # synthetic vehicles drive straight at constant speed: constant velocity is near exact
    assert report["rows"][CV_ROW]["min_fde_1"] < 0.5
    assert not any(k.startswith("inconsistency") for k in report["rows"][CV_ROW])


def test_evaluate_baseline_has_its_inconsistency(tmp_path: Path) -> None:
    # --max-shift gives the constant-velocity row its own curve (the trivial row of Fig. 4)
    test = write_synthetic(tmp_path / "test", 10, 2)
    out = tmp_path / "eval"
    result = CliRunner().invoke(cli, ["evaluate", "--baseline", "cv", "--shards", str(test),
                                      "--max-shift", "2", "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    row = json.loads((out / "metrics.json").read_text())["rows"][CV_ROW]
    assert {"inconsistency_s1", "inconsistency_s2"} <= set(row)
    # the synthetic vehicles' recorded velocity is exact and their positions carry 2 cm of
    # noise: each window's start moves by the noise alone
    assert 0 <= row["inconsistency_s1"] < 0.2
