"""teachers.data.geometry: hand-worked cases, and bitwise equality with the copies it replaced."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from teachers.data.geometry import (
    heading_unit_vector,
    resample_polyline,
    segment_lengths_m,
    vector_length,
    velocity_from_speed,
    wrap_angle_rad,
)

PI = math.pi


def bits(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, np.float64).view(np.int64)


# ----------------------------------------------------------------------------- hand cases


@pytest.mark.parametrize(("angle", "expected"), [
    (0.0, 0.0),
    (PI / 2, PI / 2),
    (PI, -PI),                       # the seam: +pi maps to -pi
    (-PI, -PI),
    (3 * PI / 2, -PI / 2),
    (-3 * PI / 2, PI / 2),
    (2 * PI, 0.0),
    (5 * PI + 0.25, -PI + 0.25),
    (-0.1, -0.1),
], ids=["zero", "quarter", "plus-pi", "minus-pi", "three-quarters", "minus-three-quarters",
        "full-turn", "two-and-a-half-turns", "small-negative"])
def test_wrap_angle_hand_cases(angle: float, expected: float) -> None:
    out = wrap_angle_rad(np.array([angle]))
    assert out.dtype == np.float64
    assert out[0] == pytest.approx(expected, abs=1e-12)
    assert -PI <= out[0] < PI


@pytest.mark.parametrize(("vector", "length"), [
    ((3.0, 4.0), 5.0), ((0.0, 0.0), 0.0), ((-5.0, 12.0), 13.0), ((1e200, 1e200), 1e200 * 2**0.5),
], ids=["3-4-5", "zero", "5-12-13", "no-overflow"])
def test_vector_length_hand_cases(vector: tuple[float, float], length: float) -> None:
    assert vector_length(np.array(vector)) == pytest.approx(length, rel=1e-15)


def test_segment_lengths_of_an_l_shape() -> None:
    points = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, -1.0]])
    np.testing.assert_array_equal(segment_lengths_m(points), [5.0, 0.0, 5.0])


@pytest.mark.parametrize(("heading", "unit"), [
    (0.0, (1.0, 0.0)), (PI / 2, (0.0, 1.0)), (PI, (-1.0, 0.0)), (-PI / 2, (0.0, -1.0)),
], ids=["east", "north", "west", "south"])
def test_heading_unit_vector_and_velocity(heading: float, unit: tuple[float, float]) -> None:
    np.testing.assert_allclose(heading_unit_vector(np.array([heading]))[0], unit, atol=1e-15)
    np.testing.assert_allclose(velocity_from_speed(np.array([2.0]), np.array([heading]))[0],
                               2.0 * np.array(unit), atol=1e-15)


@pytest.mark.parametrize(("line", "num", "expected"), [
    ([[0, 0], [10, 0]], 5, [[0, 0], [2.5, 0], [5, 0], [7.5, 0], [10, 0]]),
    ([[0, 0], [10, 0], [10, 10]], 3, [[0, 0], [10, 0], [10, 10]]),
    ([[0, 0], [0, 0], [0, 0]], 4, [[0, 0]] * 4),                 # zero length: first vertex
    ([[0, 0], [1, 0], [1, 0], [4, 0]], 5, [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]),
], ids=["straight", "corner", "zero-length", "repeated-vertex"])
def test_resample_polyline_hand_cases(line: list[list[float]], num: int,
                                      expected: list[list[float]]) -> None:
    out = resample_polyline(np.array(line, np.float64), num)
    assert out.shape == (num, 2)
    np.testing.assert_allclose(out, expected, atol=1e-12)


# ----------------------------------------------------------------------------- the old copies


def _wrap_sumo(angle_rad: np.ndarray) -> np.ndarray:
    # teachers.data.sources.sumo.adapter.wrap_angle before the move.
    return np.mod(np.asarray(angle_rad, np.float64) + np.pi, 2.0 * np.pi) - np.pi


def _wrap_commonroad_and_timing(angle: np.ndarray) -> np.ndarray:
    # commonroad.reader._wrap_angle_rad and the two inline copies in timing.resample_tracks;
    # every caller passes float64 arrays.
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _resample_commonroad(points_m: np.ndarray, num_points: int) -> np.ndarray:
    # teachers.data.sources.commonroad.reader.resample_polyline before the move.
    seg = np.hypot(*np.diff(points_m, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0.0:
        return np.repeat(points_m[:1], num_points, axis=0)
    target = np.linspace(0.0, arc[-1], num_points)
    return np.stack([np.interp(target, arc, points_m[:, 0]),
                     np.interp(target, arc, points_m[:, 1])], axis=1)


EDGE_ANGLES = np.array([0.0, -0.0, PI, -PI, 2 * PI, -2 * PI, 3 * PI, -3 * PI,
                        np.nextafter(PI, 4.0), np.nextafter(PI, 0.0), np.nextafter(-PI, -4.0),
                        np.nextafter(-PI, 0.0), 1e-300, -1e-300, 1e6 * PI, -1e6 * PI,
                        np.deg2rad(90.0), np.pi / 2.0 - np.deg2rad(359.99)])


def test_wrap_angle_equals_every_old_copy_bitwise_on_edges_and_many_random_angles() -> None:
    rng = np.random.default_rng(0)
    angles = np.concatenate([EDGE_ANGLES, rng.uniform(-4 * PI, 4 * PI, 200_000),
                             rng.normal(scale=1e3, size=10_000),
                             # SUMO's input: 90 degrees minus an FCD angle in [0, 360).
                             np.pi / 2.0 - np.deg2rad(rng.uniform(0.0, 360.0, 10_000)),
                             np.pi / 2.0 - np.deg2rad(np.round(rng.uniform(0, 360, 10_000), 2))])
    new = wrap_angle_rad(angles)
    np.testing.assert_array_equal(bits(new), bits(_wrap_sumo(angles)))
    np.testing.assert_array_equal(bits(new), bits(_wrap_commonroad_and_timing(angles)))


@settings(max_examples=200, deadline=None)
@given(hnp.arrays(np.float64, st.integers(1, 50),
                  elements=st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)))
def test_wrap_angle_equals_old_copies_property(angles: np.ndarray) -> None:
    new = wrap_angle_rad(angles)
    np.testing.assert_array_equal(bits(new), bits(_wrap_sumo(angles)))
    np.testing.assert_array_equal(bits(new), bits(_wrap_commonroad_and_timing(angles)))


@settings(max_examples=200, deadline=None)
@given(hnp.arrays(np.float64, st.tuples(st.integers(2, 30), st.just(2)),
                  elements=st.floats(-1e5, 1e5, allow_nan=False, allow_infinity=False)),
       st.integers(2, 40))
def test_resample_polyline_equals_the_commonroad_copy(points: np.ndarray, num: int) -> None:
    np.testing.assert_array_equal(bits(resample_polyline(points, num)),
                                  bits(_resample_commonroad(points, num)))


@settings(max_examples=200, deadline=None)
@given(hnp.arrays(np.float64, st.integers(1, 40),
                  elements=st.floats(-10 * PI, 10 * PI, allow_nan=False)),
       st.floats(-40.0, 40.0, allow_nan=False))
def test_unit_vector_and_velocity_equal_the_inline_copies(heading: np.ndarray,
                                                           speed: float) -> None:
    speeds = np.full(heading.shape, speed)
    # sumo front_to_center / build_tracks and commonroad.reader, before the move
    unit_old = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    velocity_old = speeds[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    np.testing.assert_array_equal(bits(heading_unit_vector(heading)), bits(unit_old))
    np.testing.assert_array_equal(bits(velocity_from_speed(speeds, heading)), bits(velocity_old))
    jump_old = np.hypot(*np.diff(unit_old, axis=0).T)  # sumo segment_starts
    np.testing.assert_array_equal(bits(segment_lengths_m(unit_old)), bits(jump_old))
