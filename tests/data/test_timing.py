"""Sampling rate against motion, and resampling: hand-worked tracks and real recordings."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from teachers.data.sources.commonroad.adapter import CommonRoadConfig, file_windows
from teachers.data.sources.commonroad.reader import read_commonroad_file
from teachers.data.sources.timing import check_time_step, implied_time_step_s, resample_tracks
from teachers.errors import InvalidValueError
from tests.data.test_commonroad import tiny_scenario_xml


def _straight(speed_mps: float, dt_s: float, steps: int = 60, tracks: int = 2):
    t = np.arange(steps) * dt_s
    xy = np.zeros((tracks, steps, 2))
    xy[:, :, 0] = speed_mps * t
    xy[:, :, 1] = np.arange(tracks)[:, None] * 3.5
    return xy, np.ones((tracks, steps), bool), np.full((tracks, steps), speed_mps)


@pytest.mark.parametrize(("speed", "dt"), [(10.0, 0.1), (5.0, 0.04), (30.0, 0.2)])
def test_implied_time_step_of_constant_speed(speed: float, dt: float) -> None:
    xy, valid, sp = _straight(speed, dt)
    assert implied_time_step_s(xy, valid, sp) == pytest.approx(dt)


def test_standing_or_short_tracks_give_no_verdict() -> None:
    xy, valid, sp = _straight(1.0, 0.1)  # below the 2 m/s of a moving vehicle
    assert implied_time_step_s(xy, valid, sp) is None
    xy, valid, sp = _straight(10.0, 0.1, steps=6, tracks=1)  # 5 pairs < 20
    assert implied_time_step_s(xy, valid, sp) is None


@pytest.mark.parametrize(("stated", "implied", "ok"), [
    (0.1, 0.1, True), (0.1, 0.12, True), (0.1, 0.2, False), (0.1, 0.04, False),
    (0.1, None, True)])
def test_check_time_step(stated: float, implied: float | None, ok: bool) -> None:
    if ok:
        check_time_step(stated, implied, "f.xml")
        return
    with pytest.raises(InvalidValueError, match=r"f.xml: the stated time step 0.1 s \(10 Hz\)"):
        check_time_step(stated, implied, "f.xml")


def test_resample_integer_ratio_keeps_recorded_steps() -> None:
    xy, valid, sp = _straight(10.0, 0.05, steps=9, tracks=1)  # 20 Hz
    heading = np.zeros((1, 9))
    vel = np.stack([sp, 0 * sp], -1)
    out = resample_tracks(xy, heading, vel, valid, 0.05, 0.1, "f")
    np.testing.assert_array_equal(out[0], xy[:, ::2])
    assert out[3].shape == (1, 5)


def test_resample_25_to_10_hz_interpolates_between_recorded_steps() -> None:
    xy, valid, sp = _straight(10.0, 0.04, steps=26, tracks=1)  # 1 s at 25 Hz
    heading = np.full((1, 26), np.pi - 0.01)
    heading[0, 1::2] = -np.pi + 0.01  # crossing the +-pi seam every step
    vel = np.stack([sp, 0 * sp], -1)
    valid[0, 10] = False  # input step 10 = 0.4 s: output step 4 (t = 0.4 s) sits on it
    out_xy, out_heading, _, out_valid = resample_tracks(xy, heading, vel, valid, 0.04, 0.1, "f")
    assert out_xy.shape == (1, 11, 2)
    # output step k is t = 0.1 k s, where x = 10 m/s * t
    expect = 1.0 * np.arange(11)
    ok = out_valid[0]
    np.testing.assert_allclose(out_xy[0, ok, 0], expect[ok], atol=1e-9)
    assert not ok[4] and ok.sum() == 10
    assert np.all(np.abs(np.abs(out_heading[0, ok]) - np.pi) < 0.02)  # the short arc


def test_coarser_recording_is_refused() -> None:
    xy, valid, sp = _straight(10.0, 0.2, steps=10, tracks=1)
    with pytest.raises(InvalidValueError, match="5 Hz, below the shard rate 10 Hz"):
        resample_tracks(xy, np.zeros((1, 10)), np.zeros((1, 10, 2)), valid, 0.2, 0.1, "f")


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "ZAM_Test-1_1_T-1.xml"
    path.write_text(text)
    return path


def test_commonroad_file_whose_time_step_its_motion_contradicts(tmp_path: Path) -> None:
    # the tiny file moves 1 m per step at 10 m/s: 0.1 s. Stated 0.2 s ("3 s" would be 6 s).
    text = tiny_scenario_xml("2018b")
    path = _file(tmp_path, re.sub(r'timeStepSize="0\.1"', 'timeStepSize="0.2"', text))
    with pytest.raises(InvalidValueError, match=r"implies 0.1 s \(10 Hz"):
        read_commonroad_file(path)
    # the user's override is taken as is
    record = read_commonroad_file(path, time_step_s=0.1)
    assert record.dt_s == pytest.approx(0.1)
    windows = file_windows(record, CommonRoadConfig(time_step_s=0.1))
    assert len(windows) == 5 and windows[0].sample_rate_hz == pytest.approx(10.0)


def test_commonroad_shard_rate_resamples_and_keeps_seconds(tmp_path: Path) -> None:
    path = _file(tmp_path, tiny_scenario_xml("2018b"))
    native = read_commonroad_file(path)
    half = read_commonroad_file(path, sample_rate_hz=5.0)  # every 2nd step
    assert half.dt_s == pytest.approx(0.2) and half.file_steps_per_step == pytest.approx(2.0)
    np.testing.assert_array_equal(half.xy_m, native.xy_m[:, ::2])
    cfg = CommonRoadConfig(history_steps=10, future_steps=15, extra_steps=2, stride_steps=5,
                           sample_rate_hz=5.0)
    windows = file_windows(half, cfg)
    assert windows and all(w.sample_rate_hz == pytest.approx(5.0) for w in windows)
    # a window's id names the file's own time step
    first = windows[0].scenario_id.rsplit("/", 1)[1]
    assert int(first) % 2 == native.first_step % 2
    with pytest.raises(InvalidValueError, match="10 Hz, below the shard rate 20 Hz"):
        read_commonroad_file(path, sample_rate_hz=20.0)


def test_real_ngsim_files_pass_the_check(ngsim_dir: Path) -> None:
    for name in ("USA_Lanker-2_11_T-1.xml", "USA_US101-22_1_T-1.xml", "USA_Peach-4_6_T-1.xml"):
        record = read_commonroad_file(ngsim_dir / name)
        speed = np.linalg.norm(record.velocity_mps, axis=-1)
        implied = implied_time_step_s(record.xy_m, record.valid, speed)
        assert implied == pytest.approx(0.1, rel=0.01), name
