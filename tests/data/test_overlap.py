"""Shared vehicles across files: the similarity fit, the matcher and the file groups."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.sources.overlap import (
    OverlapConfig,
    SharedTrack,
    find_shared_tracks,
    group_files,
    similarity_fit,
    valid_runs,
)
from teachers.errors import ConfigError, InvalidValueError

DT_S = 0.1


def vehicle(steps: int, seed: int, base_mps: float = 10.0) -> np.ndarray:
    """``[steps, 2]`` a vehicle whose speed and heading both vary (enough evidence)."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * DT_S
    speed = base_mps + rng.uniform(1, 3) * np.sin(rng.uniform(0.3, 1.5) * t + rng.uniform(0, 6)) \
        + rng.normal(0, 0.3, steps)
    heading = rng.uniform(-3, 3) + rng.uniform(0.02, 0.2) * np.sin(rng.uniform(0.2, 0.6) * t)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * (speed * DT_S)[:, None]
    return rng.uniform(-50, 50, 2) + np.cumsum(step, axis=0)


def transform(xy: np.ndarray, rotation_rad: float, scale: float, shift: np.ndarray) -> np.ndarray:
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    return scale * xy @ np.array([[c, s], [-s, c]]) + shift


def file_of(tracks: list[tuple[np.ndarray, int]], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """A file's ``[A, W, 2]`` / ``[A, W]`` from (positions, first step) per track."""
    xy = np.zeros((len(tracks), steps, 2))
    valid = np.zeros((len(tracks), steps), bool)
    for a, (points, first) in enumerate(tracks):
        xy[a, first:first + len(points)] = points
        valid[a, first:first + len(points)] = True
    return xy, valid


# ----------------------------------------------------------------------------- similarity fit

@pytest.mark.parametrize(("rotation_rad", "scale", "shift"), [
    (0.0, 1.0, (0.0, 0.0)),
    (0.0, 1.0, (120.5, -33.0)),
    (0.70, 1.027, (-400.0, 12.0)),
    (-2.5, 0.95, (3.0, 3.0)),
    (3.0, 1.0, (0.0, 0.0)),
], ids=["identity", "shift", "rotated-scaled", "negative-angle", "near-pi"])
def test_similarity_fit_recovers_the_transform(rotation_rad: float, scale: float,
                                               shift: tuple[float, float]) -> None:
    src = vehicle(40, 0)
    fit = similarity_fit(src, transform(src, rotation_rad, scale, np.array(shift)))
    assert fit.scale == pytest.approx(scale, abs=1e-9)
    assert fit.rotation_rad == pytest.approx(rotation_rad, abs=1e-9)
    assert fit.rmse_m == pytest.approx(0.0, abs=1e-6)
    moved = transform(src, fit.rotation_rad, fit.scale, fit.translation_m)
    np.testing.assert_allclose(moved, transform(src, rotation_rad, scale, np.array(shift)),
                               atol=1e-6)


def test_similarity_fit_of_a_point_is_degenerate() -> None:
    src = np.ones((5, 2))
    fit = similarity_fit(src, src + 2.0)
    assert fit.scale == 0.0 and fit.rmse_m == 0.0


@pytest.mark.parametrize(("src", "dst"), [
    (np.zeros((1, 2)), np.zeros((1, 2))),
    (np.zeros((3, 2)), np.zeros((4, 2))),
    (np.full((3, 2), np.nan), np.zeros((3, 2))),
], ids=["one-point", "shapes", "nan"])
def test_similarity_fit_refuses(src: np.ndarray, dst: np.ndarray) -> None:
    with pytest.raises(InvalidValueError):
        similarity_fit(src, dst)


@pytest.mark.parametrize(("valid", "min_points", "expected"), [
    ([1, 1, 0, 1, 1, 1], 2, [(0, 2), (3, 6)]),
    ([1, 1, 0, 1, 1, 1], 3, [(3, 6)]),
    ([0, 0], 1, []),
    ([1, 1, 1], 1, [(0, 3)]),
])
def test_valid_runs(valid: list[int], min_points: int, expected: list[tuple[int, int]]) -> None:
    assert valid_runs(np.array(valid, bool), min_points) == expected


# ----------------------------------------------------------------------------- the matcher

def test_one_vehicle_under_a_new_id_in_a_rotated_shifted_frame() -> None:
    shared = vehicle(80, 1)
    file0 = file_of([(vehicle(100, 2), 0), (shared, 10), (vehicle(60, 3), 30)], 120)
    # The second file sees the vehicle 25 steps later in its own clock, rotated, shifted and
    # scaled by a few percent, as another row (id), beside vehicles of its own.
    moved = transform(shared, 0.70, 1.027, np.array([500.0, -200.0]))
    file1 = file_of([(vehicle(90, 4), 0), (vehicle(70, 5), 5), (moved, 35)], 130)
    found = find_shared_tracks([file0[0], file1[0]], [file0[1], file1[1]], DT_S)
    assert len(found) == 1
    hit = found[0]
    assert (hit.file_a, hit.track_a, hit.file_b, hit.track_b, hit.lag_steps) == (0, 1, 1, 2, 25)
    assert hit.overlap_steps == 80
    assert hit.scale == pytest.approx(1.027, abs=1e-9)
    assert hit.rotation_rad == pytest.approx(0.70, abs=1e-9)


def test_files_that_share_no_vehicle() -> None:
    files = [file_of([(vehicle(100, 10 * f + a), 0) for a in range(4)], 100) for f in range(3)]
    assert find_shared_tracks([f[0] for f in files], [f[1] for f in files], DT_S) == []


def test_a_vehicle_that_touches_a_file_for_a_few_steps_is_no_evidence() -> None:
    shared = vehicle(80, 1)
    file0 = file_of([(shared, 0)], 80)
    file1 = file_of([(shared[-12:] + 5.0, 0)], 40)  # 1.1 s of it: shorter than 2 s
    assert find_shared_tracks([file0[0], file1[0]], [file0[1], file1[1]], DT_S) == []
    file2 = file_of([(shared[-25:] + 5.0, 0)], 40)  # 2.4 s: enough
    found = find_shared_tracks([file0[0], file2[0]], [file0[1], file2[1]], DT_S)
    assert [(s.track_a, s.track_b, s.lag_steps) for s in found] == [(0, 0, -55)]


def test_stop_and_wait_and_cruising_are_no_evidence() -> None:
    steps = 60
    parked = np.repeat([[5.0, 5.0]], steps, axis=0)
    # creeping forward then stopping: speeds below 1 m/s
    creep = np.stack([np.linspace(0, 2.0, steps), np.zeros(steps)], axis=1)
    cruise = np.stack([np.arange(steps) * 1.4, np.zeros(steps)], axis=1)  # 14 m/s, straight
    file0 = file_of([(parked, 0), (creep, 0), (cruise, 0)], steps)
    file1 = file_of([(parked + 40.0, 0), (creep[::-1] + 3.0, 0), (cruise + [0.0, 3.5], 0)], steps)
    assert find_shared_tracks([file0[0], file1[0]], [file0[1], file1[1]], DT_S) == []


def test_the_same_file_twice_is_every_track() -> None:
    xy, valid = file_of([(vehicle(60, a), a) for a in range(3)], 70)
    found = find_shared_tracks([xy, xy], [valid, valid], DT_S)
    assert [(s.track_a, s.track_b, s.lag_steps) for s in found] == [(0, 0, 0), (1, 1, 0),
                                                                      (2, 2, 0)]


@settings(max_examples=20, deadline=None)
@given(rotation=st.floats(-3.1, 3.1), scale=st.floats(0.95, 1.05),
       lag=st.integers(-20, 20), seed=st.integers(0, 1000))
def test_found_under_any_similarity_and_lag(rotation: float, scale: float, lag: int,
                                            seed: int) -> None:
    shared = vehicle(50, seed)
    file0 = file_of([(vehicle(70, seed + 1), 0), (shared, 20)], 70)
    file1 = file_of([(transform(shared, rotation, scale, np.array([1e3, 2e3])), 20 + lag)], 90)
    found = find_shared_tracks([file0[0], file1[0]], [file0[1], file1[1]], DT_S)
    assert [(s.track_a, s.track_b, s.lag_steps) for s in found] == [(1, 0, lag)]


def test_matcher_refuses_bad_input() -> None:
    xy, valid = file_of([(vehicle(30, 0), 0)], 30)
    with pytest.raises(InvalidValueError):
        find_shared_tracks([xy], [valid[:, :10]], DT_S)
    with pytest.raises(InvalidValueError):
        find_shared_tracks([xy], [valid], 0.0)
    bad = xy.copy()
    bad[0, 3] = np.nan
    with pytest.raises(InvalidValueError):
        find_shared_tracks([bad], [valid], DT_S)


@pytest.mark.parametrize("field", ["min_overlap_s", "max_rmse_m", "key_tolerance"])
def test_config_refuses_non_positive(field: str) -> None:
    with pytest.raises(ConfigError):
        OverlapConfig(**{field: 0.0})


# ----------------------------------------------------------------------------- groups

def _hit(a: int, b: int, track: int = 0) -> SharedTrack:
    return SharedTrack(a, track, b, track, 0, 30, 1.0, 0.0, 0.0)


@pytest.mark.parametrize(("num", "shared", "linked", "labels", "counts"), [
    (3, [], [], [0, 1, 2], [0, 0, 0]),
    (3, [_hit(0, 2)], [], [0, 1, 0], [1, 0]),
    (4, [_hit(0, 1), _hit(1, 2), _hit(1, 2, 1)], [], [0, 0, 0, 1], [3, 0]),
    (4, [_hit(2, 3)], [(0, 3)], [0, 1, 0, 0], [1, 0]),
    (2, [_hit(0, 1), _hit(0, 1)], [], [0, 0], [1]),
], ids=["none", "one-pair", "chain", "linked-by-name", "same-pair-twice"])
def test_group_files(num: int, shared: list[SharedTrack], linked: list[tuple[int, int]],
                     labels: list[int], counts: list[int]) -> None:
    groups = group_files(num, shared, linked)
    assert groups.labels.tolist() == labels
    assert groups.shared_tracks.tolist() == counts


def test_group_files_refuses_unknown_file() -> None:
    with pytest.raises(InvalidValueError):
        group_files(2, [_hit(0, 5)])


def test_a_copy_that_runs_on_into_another_vehicle_is_found_on_its_common_part() -> None:
    shared = vehicle(40, 11)
    other = vehicle(60, 12)
    # File 1's track is the shared vehicle for 40 steps, then continues as another motion.
    joined = np.concatenate([shared, shared[-1] + np.cumsum(np.diff(other, axis=0)[:30]
                                                             * [1.0, -1.0], axis=0)])
    file0 = file_of([(np.concatenate([shared, shared[-1] + np.cumsum(
        np.diff(other, axis=0)[:30], axis=0)]), 0)], 70)
    file1 = file_of([(transform(joined, 0.3, 1.0, np.array([5.0, 5.0])), 0)], 70)
    found = find_shared_tracks([file0[0], file1[0]], [file0[1], file1[1]], DT_S)
    assert [(s.track_a, s.track_b, s.lag_steps) for s in found] == [(0, 0, 0)]
    assert 21 <= found[0].overlap_steps < 70


def test_prove_shared_whole_or_parts() -> None:
    from teachers.data.sources.overlap import prove_shared

    track = vehicle(50, 3)
    moved = transform(track, 1.0, 1.0, np.array([3.0, 4.0]))
    fit, steps = prove_shared(track, moved, 21, OverlapConfig())
    assert steps == 50 and fit.rmse_m < 1e-9
    assert prove_shared(track, transform(vehicle(50, 4), 1.0, 1.0, np.zeros(2)), 21,
                        OverlapConfig()) is None
