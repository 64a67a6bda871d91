"""Tables from the official ``motion_metrics_test.cc`` and ``motion_metrics_utils_test.cc``.

Every row's id names the C++ test it translates (``<file>::<TEST name>[/<sub-case>]``); rows
marked ``own`` are hand-worked cases of this module's own (overlaps, which the official tests
do not exercise).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.errors import ConfigError, MetricInputError
from teachers.metrics.womd import (
    NUM_TRAJECTORY_TYPES,
    PrecisionSamples,
    TrajectoryType,
    WomdMetricsConfig,
    WomdObjectType,
    WomdScene,
    WomdStepConfig,
    average_angle,
    average_precision,
    box_corners,
    boxes_overlap,
    classify_track,
    joint_object_type,
    joint_trajectory_type,
    mean_average_precision,
    min_ade,
    min_fde,
    mode_matches,
    overlaps,
    pr_curve,
    precision_samples,
    predicted_headings,
    prediction_to_track_step,
    subsample_prediction,
    womd_metrics,
)

MM = "motion_metrics_test"
UT = "motion_metrics_utils_test"

# ---------------------------------------------------------------- the synthetic joint scenario
# CreateTestScenario: two vehicles, 5 states at 10 Hz, current state 0; GetTestConfig.
TEST_CONFIG = WomdMetricsConfig(
    track_steps_per_second=10, prediction_steps_per_second=10, track_history_samples=0,
    track_future_samples=4, speed_lower_bound_mps=1.4, speed_upper_bound_mps=11.0,
    speed_scale_lower=1.0, speed_scale_upper=1.0,
    step_configurations=(WomdStepConfig(3, 1.0, 2.0),), max_predictions=6)
VELOCITY_SCALING_CONFIG = dataclasses.replace(
    TEST_CONFIG, speed_scale_lower=0.5, speed_scale_upper=1.0, speed_lower_bound_mps=1.0,
    speed_upper_bound_mps=3.0)


def _scenario(track1_zeroed: bool = False, track2_velocity: tuple[float, float] = (-10.0, 0.0),
              track2_type: int = WomdObjectType.VEHICLE) -> dict[str, np.ndarray]:
    """``CreateTestScenario`` as arrays ``[S=1, A=2, T_all=5, ...]``, with the tests' edits."""
    xy = np.zeros((1, 2, 5, 2))
    xy[0, 0] = [[2, 2], [4, 4], [6, 6], [8, 8], [10, 10]]
    xy[0, 1] = [[-1, 0], [-2, 0], [-3, 0], [-4, 0], [-5, 0]]
    heading = np.zeros((1, 2, 5))
    heading[0, 0], heading[0, 1] = 0.78539816, 3.14159
    velocity = np.zeros((1, 2, 5, 2))
    velocity[0, 0, 0] = (20.0, 20.0)
    velocity[0, 1, 0] = track2_velocity
    if track1_zeroed:
        xy[0, 0] = 0.0
        velocity[0, 0] = 0.0
    return {"gt_xy_m": xy, "gt_heading_rad": heading, "gt_velocity_mps": velocity,
            "gt_valid": np.ones((1, 2, 5), dtype=bool),
            "object_type": np.array([[WomdObjectType.VEHICLE, track2_type]])}


def _joint(*modes: tuple[float, list[float], list[float], list[float], list[float]]
           ) -> tuple[np.ndarray, np.ndarray]:
    """``(confidence, x1, y1, x2, y2)`` per joint prediction -> ``pred [1, K, 2, 4, 2]``,
    ``scores [1, K]``."""
    pred = np.array([[np.stack([x1, y1], -1), np.stack([x2, y2], -1)]
                     for _, x1, y1, x2, y2 in modes], dtype=np.float64)[None]
    return pred, np.array([[m[0] for m in modes]])


ONE_AND_TWO = ([4, 6, 8, 10], [4, 6, 8, 10], [-2, -3, -4, -5], [0, 0, 0, 0])
EXACT = (0.5, *ONE_AND_TWO)

# (config, scenario edits, modes, expected miss rate, expected mAP or None when not checked)
SYNTHETIC_CASES = [
    pytest.param(TEST_CONFIG, {}, [EXACT], 0.0, 1.0,
                 id=f"{MM}::ComputeMissRateNoMisses"),
    pytest.param(TEST_CONFIG, {}, [(0.5, *ONE_AND_TWO[:3], [1.01] * 4)], 1.0, 0.0,
                 id=f"{MM}::ComputeMissRateLateral_2"),
    pytest.param(TEST_CONFIG, {}, [(0.5, [4, 6, 8, 9.292], [4, 6, 8, 10.708],
                                    *ONE_AND_TWO[2:])], 1.0, 0.0,
                 id=f"{MM}::ComputeMissRateLateral_1"),
    pytest.param(TEST_CONFIG, {}, [(0.5, *ONE_AND_TWO[:2], [-2, -3, -4, -7.01], [0] * 4)],
                 1.0, 0.0, id=f"{MM}::ComputeMissRateLongitudinal_2"),
    pytest.param(TEST_CONFIG, {}, [(0.5, [4, 6, 8, 11.415], [4, 6, 8, 11.415],
                                    *ONE_AND_TWO[2:])], 1.0, 0.0,
                 id=f"{MM}::ComputeMissRateLongitudinal_1"),
    pytest.param(TEST_CONFIG, {}, [(0.5, [4, 6, 8, 11.414], [4, 6, 8, 11.414],
                                    *ONE_AND_TWO[2:])], 0.0, 1.0,
                 id=f"{MM}::ComputeNoMissLongitudinal_1"),
    pytest.param(VELOCITY_SCALING_CONFIG, {}, [(0.5, *ONE_AND_TWO[:3], [0, 0, 0, 0.75])],
                 0.0, 1.0, id=f"{MM}::ComputeVelocityScalingLatitudinal/fast"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (0.0, 0.0)},
                 [(0.5, *ONE_AND_TWO[:3], [0, 0, 0, 0.75])], 1.0, None,
                 id=f"{MM}::ComputeVelocityScalingLatitudinal/stopped"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (1.9999, 0.0)},
                 [(0.5, *ONE_AND_TWO[:3], [0, 0, 0, 0.75])], 1.0, None,
                 id=f"{MM}::ComputeVelocityScalingLatitudinal/just_below"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (2.001, 0.0)},
                 [(0.5, *ONE_AND_TWO[:3], [0, 0, 0, 0.75])], 0.0, None,
                 id=f"{MM}::ComputeVelocityScalingLatitudinal/just_above"),
    pytest.param(VELOCITY_SCALING_CONFIG, {},
                 [(0.5, *ONE_AND_TWO[:2], [-2, -3, -4, -6.5], [0] * 4)], 0.0, 1.0,
                 id=f"{MM}::ComputeVelocityScalingLongitudinal/fast"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (0.0, 0.0)},
                 [(0.5, *ONE_AND_TWO[:2], [-2, -3, -4, -6.5], [0] * 4)], 1.0, None,
                 id=f"{MM}::ComputeVelocityScalingLongitudinal/stopped"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (1.9999, 0.0)},
                 [(0.5, *ONE_AND_TWO[:2], [-2, -3, -4, -6.5], [0] * 4)], 1.0, None,
                 id=f"{MM}::ComputeVelocityScalingLongitudinal/just_below"),
    pytest.param(VELOCITY_SCALING_CONFIG, {"track2_velocity": (2.001, 0.0)},
                 [(0.5, *ONE_AND_TWO[:2], [-2, -3, -4, -6.5], [0] * 4)], 0.0, None,
                 id=f"{MM}::ComputeVelocityScalingLongitudinal/just_above"),
    pytest.param(TEST_CONFIG, {}, [(0.5, [4, 6, 8, 9.294], [4, 6, 8, 10.706],
                                    *ONE_AND_TWO[2:])], 0.0, 1.0,
                 id=f"{MM}::ComputeNoMissLateral_2"),
    pytest.param(TEST_CONFIG, {}, [(0.8, *ONE_AND_TWO[:2], [-2, -3, -4, -7.01], [0] * 4),
                                   EXACT], 0.0, 0.5,
                 id=f"{MM}::TwoJointPredictionsNoMiss"),
    pytest.param(TEST_CONFIG, {}, [(0.8, *ONE_AND_TWO[:2], [-2, -3, -4, -7.01], [0] * 4),
                                   (0.5, [4, 6, 8, 14], [4, 6, 8, 14], *ONE_AND_TWO[2:])],
                 1.0, 0.0, id=f"{MM}::TwoJointPredictionsMiss"),
]


@pytest.mark.parametrize(("config", "edits", "modes", "want_miss_rate", "want_map"),
                         SYNTHETIC_CASES)
def test_synthetic_joint_miss_rate_and_map(config: WomdMetricsConfig, edits: dict,
                                           modes: list, want_miss_rate: float,
                                           want_map: float | None) -> None:
    pred, scores = _joint(*modes)
    bundle = womd_metrics(pred, scores, config=config, **_scenario(**edits))[
        WomdObjectType.VEHICLE, 3]
    assert bundle.miss_rate == want_miss_rate
    if want_map is not None:
        assert bundle.mean_average_precision == want_map


def test_two_joint_predictions_object_and_trajectory_types() -> None:
    """``motion_metrics_test::TwoJointPredictionsObjectAndTrajectoryTypes``."""
    zeros = [0.0] * 4
    pred, scores = _joint((0.8, zeros, zeros, [-2, -3, -4, -7.01], zeros),
                          (0.5, zeros, zeros, [-2, -3, -4, -5], zeros))
    scenario = _scenario(track1_zeroed=True, track2_type=WomdObjectType.PEDESTRIAN)
    result = womd_metrics(pred, scores, config=TEST_CONFIG, **scenario)
    assert set(result) == {(WomdObjectType.PEDESTRIAN, 3)}
    bundle = result[WomdObjectType.PEDESTRIAN, 3]
    assert bundle.miss_rate == 0.0
    assert bundle.mean_average_precision == 0.5
    # the STRAIGHT bucket holds the one trajectory, STATIONARY none
    kinds = np.stack([classify_track(scenario["gt_xy_m"][:, a], scenario["gt_heading_rad"][:, a],
                                     scenario["gt_velocity_mps"][:, a],
                                     scenario["gt_valid"][:, a], 0) for a in range(2)], 1)
    assert kinds.tolist() == [[TrajectoryType.STATIONARY, TrajectoryType.STRAIGHT]]
    match, scored = mode_matches(pred, scenario["gt_xy_m"], scenario["gt_heading_rad"],
                                 scenario["gt_velocity_mps"], scenario["gt_valid"],
                                 TEST_CONFIG.step_configurations[0], TEST_CONFIG)
    samples = precision_samples(match, scored, scores, joint_trajectory_type(kinds), soft=False,
                                config=TEST_CONFIG)
    assert samples.num_trajectories[TrajectoryType.STATIONARY] == 0
    assert samples.num_trajectories[TrajectoryType.STRAIGHT] == 1
    assert joint_object_type(scenario["object_type"]).tolist() == [WomdObjectType.PEDESTRIAN]


def test_compute_min_ade() -> None:
    """``motion_metrics_test::ComputeMinADE``."""
    pred, scores = _joint((0.5, [4, 6, 8, 10], [0] * 4, [0] * 4, [2, 3, 4, 5]),
                          (0.5, [14, 16, 18, 20], [0] * 4, [0] * 4, [22, 23, 24, 25]))
    scenario = _scenario()
    bundle = womd_metrics(pred, scores, config=TEST_CONFIG, **scenario)[
        WomdObjectType.VEHICLE, 3]
    assert bundle.min_ade_m == pytest.approx(5.97487, abs=1e-4)
    assert bundle.min_fde_m == pytest.approx(8.53553, abs=1e-4)
    gt, valid = scenario["gt_xy_m"], scenario["gt_valid"]
    assert min_ade(pred, gt, valid, 3, TEST_CONFIG) == pytest.approx([5.97487], abs=1e-4)
    assert min_fde(pred, gt, valid, 3, TEST_CONFIG) == pytest.approx([8.53553], abs=1e-4)


# InvalidJointPredictions (an object twice in one joint prediction) and
# MissingObjectPredictions (predictions for objects not in the scenario) are object-id checks
# of the proto API; arrays align predictions to tracks by position, so their analogue is a
# shape that disagrees, refused by name.
@pytest.mark.parametrize("pred_shape", [
    pytest.param((1, 2, 1, 4, 2), id=f"{MM}::InvalidJointPredictions(analogue:agents)"),
    pytest.param((1, 2, 2, 3, 2), id=f"{MM}::MissingObjectPredictions(analogue:steps)"),
])
def test_predictions_that_do_not_fit_the_tracks_are_refused(pred_shape: tuple) -> None:
    with pytest.raises(MetricInputError, match="pred_xy_m"):
        womd_metrics(np.zeros(pred_shape), np.ones((1, 2)), config=TEST_CONFIG, **_scenario())


# ----------------------------------------------------------------------- PR curve and AP
SAMPLES_1 = [(.3, True), (.7, False), (.4, True), (.8, True), (.5, False), (.2, True)]
SAMPLES_EQUAL = [(.8, True), (.5, False), (.5, True), (.5, True), (.5, False), (.5, False)]

# (samples, total_gt_count, expected (recall, precision) per sorted sample)
PR_CASES = [
    pytest.param(SAMPLES_1, 6, [(1 / 6, 1.0), (1 / 6, 0.5), (1 / 6, 1 / 3), (1 / 3, 0.5),
                                (0.5, 3 / 5), (2 / 3, 2 / 3)],
                 id=f"{MM}::ComputePrCurve"),
    pytest.param(SAMPLES_EQUAL, 6, [(1 / 6, 1.0), (1 / 6, 0.5), (1 / 6, 1 / 3), (1 / 6, 1 / 4),
                                    (1 / 3, 2 / 5), (0.5, 0.5)],
                 id=f"{MM}::ComputePrCurveEqualConfidences"),
]


@pytest.mark.parametrize(("samples", "total", "want"), PR_CASES)
def test_pr_curve(samples: list, total: int, want: list) -> None:
    precision, recall = pr_curve(*map(np.array, zip(*samples, strict=True)), total)
    np.testing.assert_allclose(recall, [r for r, _ in want], atol=1e-5)
    np.testing.assert_allclose(precision, [p for _, p in want], atol=1e-5)


AP_CASES = [
    pytest.param([(.3, True), (.7, True), (.4, False), (.8, True), (.5, False), (.2, False)],
                 4, 0.65, id=f"{MM}::ComputeMeanAveragePrecision"),
    pytest.param(SAMPLES_EQUAL, 6, 1 / 3,
                 id=f"{MM}::ComputeMeanAveragePrecisionEqualConfidences"),
    pytest.param([], 1, 0.0, id="own::no_samples"),
]


@pytest.mark.parametrize(("samples", "total", "want"), AP_CASES)
def test_average_precision(samples: list, total: int, want: float) -> None:
    conf = np.array([c for c, _ in samples], dtype=np.float64)
    tp = np.array([t for _, t in samples], dtype=bool)
    assert average_precision(conf, tp, total) == pytest.approx(want, abs=1e-4)
    buckets = PrecisionSamples(conf, tp, np.full(len(conf), TrajectoryType.LEFT_TURN),
                               np.eye(NUM_TRAJECTORY_TYPES, dtype=int)[TrajectoryType.LEFT_TURN]
                               * total)
    assert mean_average_precision(buckets) == pytest.approx(want, abs=1e-4)


# ----------------------------------------------------------------- trajectory classification
def _track(points: list[tuple[float, float]]) -> tuple[np.ndarray, ...]:
    """``CreateTrackFromPoints``: ``(xy [T, 2], heading [T], velocity [T, 2])``."""
    xy = np.asarray(points, dtype=np.float64)
    delta = np.diff(xy, axis=0)
    heading = np.arctan2(delta[:, 1], delta[:, 0])
    return xy, np.append(heading, heading[-1]), np.vstack([delta * 10, delta[-1:] * 10])


def _rotate_track(track: tuple[np.ndarray, ...], angle: float) -> tuple[np.ndarray, ...]:
    """``RotateTrack``: about the first point; headings shifted, velocities rotated."""
    xy, heading, velocity = track
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return (xy - xy[0]) @ rot.T + xy[0], heading + angle, velocity @ rot.T


def _rotate_points(points: list[tuple[float, float]], angle: float) -> list[tuple[float, float]]:
    c, s = math.cos(angle), math.sin(angle)
    return [(c * x - s * y, s * x + c * y) for x, y in points]


CLASSIFY_CASES = [
    pytest.param([(0, 0), (0, .1), (0, .2), (0, .3), (0, .4)], TrajectoryType.STATIONARY,
                 id=f"{UT}::ClassifyTrackStationary"),
    pytest.param([(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)], TrajectoryType.STRAIGHT,
                 id=f"{UT}::ClassifyTrackStraight"),
    pytest.param([(0, 0), (-1, 0.05), (-2, 0), (-3, -0.5), (-4, -0.5)], TrajectoryType.STRAIGHT,
                 id=f"{UT}::ClassifyTrackSemiStraightAcrossPiBoundary"),
    pytest.param([(0, 0), (0, 2), (0, 4), (-.5, 6), (-1.5, 8), (-2, 10), (-2.5, 12), (-3, 14),
                  (-4, 16), (-5, 18), (-5.5, 20)], TrajectoryType.STRAIGHT_LEFT,
                 id=f"{UT}::ClassifyTrackStraightLeft"),
    pytest.param([(0, 0), (0, 2), (0, 4), (.5, 6), (1.5, 8), (2, 10), (2.5, 12), (3, 14),
                  (4, 16), (5, 18), (5.5, 20)], TrajectoryType.STRAIGHT_RIGHT,
                 id=f"{UT}::ClassifyTrackStraightRight"),
    pytest.param([(0, 0), (0, 2), (0, 4), (.5, 6), (2, 8), (4, 10), (6, 12), (8, 14), (10, 16),
                  (12, 18), (14, 20)], TrajectoryType.RIGHT_TURN,
                 id=f"{UT}::ClassifyTrackRight"),
    pytest.param([(0, 0), (0, 2), (0, 4), (-.5, 6), (-2, 8), (-4, 10), (-6, 12), (-8, 14),
                  (-10, 16), (-12, 18), (-14, 20)], TrajectoryType.LEFT_TURN,
                 id=f"{UT}::ClassifyTrackLeft"),
    pytest.param([(0, 0), (-2, 2), (-2, 4), (-4, 4), (-6, 2), (-7, 0), (-8, -2), (-9, -4),
                  (-10, -6), (-12, -8), (-14, -10)], TrajectoryType.LEFT_U_TURN,
                 id=f"{UT}::ClassifyTrackLeftUTurn"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, -2), (-6, -4), (-4, -6), (-2, -8), (0, -10),
                  (2, -10), (4, -10), (6, -10)], TrajectoryType.LEFT_U_TURN,
                 id=f"{UT}::ClassifyTrackLeftUTurn180Deg"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, -2), (-6, -4), (-4, -6), (-2, -8), (0, -10),
                  (2, -10), (4, -9), (6, -8)], TrajectoryType.LEFT_U_TURN,
                 id=f"{UT}::ClassifyTrackLeftUTurnGT180Deg"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, -2), (-6, -4), (-4, -6), (-2, -8), (0, -10),
                  (2, -10), (4, -10), (6, -11)], TrajectoryType.LEFT_U_TURN,
                 id=f"{UT}::ClassifyTrackLeftUTurnLT180Deg"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, 2), (-6, 4), (-4, 6), (-2, 8), (0, 10),
                  (2, 10), (4, 10), (6, 10)], TrajectoryType.RIGHT_U_TURN,
                 id=f"{UT}::ClassifyTrackRightUTurn180Deg"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, 2), (-6, 4), (-4, 6), (-2, 8), (0, 10),
                  (2, 10), (4, 9), (6, 8)], TrajectoryType.RIGHT_U_TURN,
                 id=f"{UT}::ClassifyTrackRightUTurnGT180Deg"),
    pytest.param([(0, 0), (-2, 0), (-4, 0), (-6, 2), (-6, 4), (-4, 6), (-2, 8), (0, 10),
                  (2, 10), (4, 11), (6, 12)], TrajectoryType.RIGHT_U_TURN,
                 id=f"{UT}::ClassifyTrackRightUTurnLT180Deg"),
    pytest.param([(0, 0), (2, 2), (2, 4), (4, 4), (6, 2), (7, 0), (8, -2), (9, -4), (10, -6),
                  (12, -8), (14, -10)], TrajectoryType.RIGHT_U_TURN,
                 id=f"{UT}::ClassifyTrackRightUTurn"),
]


@pytest.mark.parametrize(("points", "want"), CLASSIFY_CASES)
def test_classify_track(points: list, want: TrajectoryType) -> None:
    """``TestTrackClassification``: the track, it rotated by .52 and -1 rad about its first
    point, and its points rotated by -pi, -pi + pi/32, ..., pi, all classified from step 1."""
    tracks = [_track(points)]
    tracks += [_rotate_track(tracks[0], angle) for angle in (.52, -1.0)]
    angle = -math.pi
    while angle <= math.pi:
        tracks.append(_track(_rotate_points(points, angle)))
        angle += math.pi / 32
    xy, heading, velocity = (np.stack(arrays) for arrays in zip(*tracks, strict=True))
    got = classify_track(xy, heading, velocity, np.ones(heading.shape, dtype=bool), 1)
    assert (got == want).all(), got


def test_classify_track_without_a_later_valid_state_is_unclassified() -> None:
    """Own: ``ClassifyTrack`` returns nullopt; here :data:`UNCLASSIFIED` (-1)."""
    xy, heading, velocity = _track([(0, 0), (0, 1), (0, 2)])
    valid = np.array([[True, True, False], [True, False, True]])
    got = classify_track(np.stack([xy, xy]), np.stack([heading, heading]),
                         np.stack([velocity, velocity]), valid, 1)
    assert got.tolist() == [-1, -1]


# -------------------------------------------------------------------------- steps and boxes
HISTORY_5 = WomdMetricsConfig(track_steps_per_second=10, prediction_steps_per_second=2,
                              track_history_samples=5, track_future_samples=80)


def test_prediction_to_track_step() -> None:
    """``motion_metrics_utils_test::PredictionToTrackStep``."""
    assert prediction_to_track_step(1, HISTORY_5) == 15


def test_current_track_step() -> None:
    """``motion_metrics_utils_test::CurrentTrackStep``."""
    assert HISTORY_5.current_track_step == 5


def _area(corners: np.ndarray) -> float:
    x, y = corners[:, 0], corners[:, 1]
    return abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))) / 2


@pytest.mark.parametrize(("use_current_box_dimensions", "want_area"), [
    pytest.param(False, 12.0, id=f"{UT}::PredictionToPolygon/future_box"),
    pytest.param(True, 8.0, id=f"{UT}::PredictionToPolygon/current_box"),
])
def test_prediction_to_polygon(use_current_box_dimensions: bool, want_area: float) -> None:
    config = WomdMetricsConfig(track_steps_per_second=1, prediction_steps_per_second=1,
                               track_history_samples=1, track_future_samples=1,
                               step_configurations=())
    length, width = np.array([2.0, 4.0, 6.0]), np.array([2.0, 2.0, 2.0])
    trajectory = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    step = (config.current_track_step if use_current_box_dimensions
            else int(prediction_to_track_step(0, config)))
    heading = predicted_headings(trajectory)
    assert heading.tolist() == [0.0, 0.0, 0.0]
    corners = box_corners(trajectory[0], heading[0], length[step], width[step])
    assert _area(corners) == want_area


@pytest.mark.parametrize(("angle_1", "angle_2", "want"), [
    pytest.param(0.0, 0.0, 0.0, id=f"{UT}::AverageAngle/zero"),
    pytest.param(0.0, math.pi, math.pi / 2, id=f"{UT}::AverageAngle/opposite"),
    pytest.param(math.pi / 2, math.pi, 3 * math.pi / 4, id=f"{UT}::AverageAngle/quarter"),
    pytest.param(-math.pi + .05, math.pi - .05, math.pi, id=f"{UT}::AverageAngle/across_pi"),
])
def test_average_angle(angle_1: float, angle_2: float, want: float) -> None:
    assert float(average_angle(angle_1, angle_2)) == pytest.approx(want, abs=1e-5)


# (box a (x, y, heading, length, width), box b, overlap?)
OVERLAP_CASES = [
    pytest.param((0, 0, 0, 4, 2), (0, 0, 0, 4, 2), True, id="own::same_box"),
    pytest.param((0, 0, 0, 4, 2), (3.9, 0, 0, 4, 2), True, id="own::bumpers_overlap"),
    pytest.param((0, 0, 0, 4, 2), (4, 0, 0, 4, 2), False, id="own::bumpers_touch"),
    pytest.param((0, 0, 0, 4, 2), (0, 2.5, 0, 4, 2), False, id="own::side_by_side"),
    pytest.param((0, 0, math.pi / 4, 2, 2), (1.5, 1.5, 0, 1, 1), False,
                 id="own::diamond_corner_gap"),
    pytest.param((0, 0, math.pi / 4, 2, 2), (1.3, 0, 0, 1, 1), True,
                 id="own::diamond_corner_overlap"),
    pytest.param((0, 0, 0, 4, 0), (0, 0, math.pi / 2, 4, 2), False, id="own::zero_width"),
]


@pytest.mark.parametrize(("box_a", "box_b", "want"), OVERLAP_CASES)
def test_boxes_overlap(box_a: tuple, box_b: tuple, want: bool) -> None:
    (xa, ya, ha, la, wa), (xb, yb, hb, lb, wb) = box_a, box_b
    assert bool(boxes_overlap(np.array([xa, ya]), ha, la, wa,
                              np.array([xb, yb]), hb, lb, wb)) is want
    assert bool(boxes_overlap(np.array([xb, yb]), hb, lb, wb,
                              np.array([xa, ya]), ha, la, wa)) is want


def test_overlap_uses_the_most_confident_mode_and_ignores_the_object_itself() -> None:
    """Own: object 0 drives along x; object 1 is parked at x = 6; mode 1 (the confident one)
    drives into it, mode 0 stops short."""
    config = TEST_CONFIG
    xy = np.zeros((1, 2, 5, 2))
    xy[0, 0, :, 0] = [0, 1, 2, 3, 4]
    xy[0, 1, :, 0] = 6.0
    size = np.full((1, 2, 5), 2.0)
    scene = WomdScene(focal_index=np.array([[0]]), xy_m=xy, heading_rad=np.zeros((1, 2, 5)),
                      length_m=size, width_m=size, valid=np.ones((1, 2, 5), dtype=bool))
    stop = np.array([[1, 0], [1.5, 0], [2, 0], [2.5, 0]])
    crash = np.array([[1, 0], [2.5, 0], [4, 0], [5.5, 0]])
    pred = np.stack([stop, crash])[None, :, None]  # [1, K=2, A=1, 4, 2]
    args = (scene.focal_index, scene.xy_m, scene.heading_rad, scene.length_m, scene.width_m,
            scene.valid)
    assert overlaps(pred, np.array([[0.2, 0.8]]), *args, 3, config).tolist() == [True]
    assert overlaps(pred, np.array([[0.8, 0.2]]), *args, 3, config).tolist() == [False]
    assert overlaps(pred, np.array([[0.2, 0.8]]), *args, 2, config).tolist() == [False]
    result = womd_metrics(pred[:, :, 0], np.array([[0.2, 0.8]]), xy[:, 0], np.zeros((1, 5)),
                          np.zeros((1, 5, 2)), np.ones((1, 5), bool),
                          np.array([WomdObjectType.CYCLIST]), config, scene)
    assert result[WomdObjectType.CYCLIST, 3].overlap_rate == 1.0


# ------------------------------------------------------------------------------- the config
def test_default_config_is_the_challenge_config() -> None:
    config = WomdMetricsConfig()
    assert (config.track_steps_per_second, config.prediction_steps_per_second) == (10, 2)
    assert (config.track_history_samples, config.track_future_samples) == (10, 80)
    assert (config.num_prediction_steps, config.num_track_steps) == (16, 91)
    assert [config.step_time_s(s.measurement_step) for s in config.step_configurations] == [
        3.0, 5.0, 8.0]
    assert [(s.lateral_miss_threshold_m, s.longitudinal_miss_threshold_m)
            for s in config.step_configurations] == [(1.0, 2.0), (1.8, 3.6), (3.0, 6.0)]
    assert (config.speed_lower_bound_mps, config.speed_upper_bound_mps,
            config.speed_scale_lower, config.speed_scale_upper) == (1.4, 11.0, 0.5, 1.0)
    assert config.max_predictions == 6
    pred_10hz = np.arange(80)[None, :, None] * np.ones(2)
    assert subsample_prediction(pred_10hz, config)[0, :, 0].tolist() == list(range(4, 80, 5))
    assert prediction_to_track_step(np.arange(16), config).tolist() == list(range(15, 91, 5))


@pytest.mark.parametrize("changes", [
    pytest.param({"prediction_steps_per_second": 3}, id="rate_not_a_divisor"),
    pytest.param({"speed_lower_bound_mps": 11.0}, id="speed_bounds_equal"),
    pytest.param({"max_predictions": 0}, id="no_predictions"),
    pytest.param({"step_configurations": (WomdStepConfig(17, 1.0, 2.0),)},
                 id="measurement_step_past_the_end"),
    pytest.param({"step_configurations": (WomdStepConfig(16, 1.0, 2.0),)},
                 id="measurement_step_one_past_the_last"),
])
def test_bad_config_is_refused(changes: dict) -> None:
    with pytest.raises(ConfigError):
        WomdMetricsConfig(**changes)


# ---------------------------------------------------------------------------- properties
SMALL = WomdMetricsConfig(track_steps_per_second=10, prediction_steps_per_second=10,
                          track_history_samples=1, track_future_samples=4,
                          step_configurations=(WomdStepConfig(1, 1.0, 2.0),
                                               WomdStepConfig(3, 1.0, 2.0)),
                          max_predictions=6)


@st.composite
def _problems(draw: st.DrawFn) -> dict[str, np.ndarray]:
    """Random small problems: ``S`` objects, ``K`` modes with distinct scores."""
    num, modes = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    gt = np.cumsum(rng.normal(0, 2, (num, SMALL.num_track_steps, 2)), axis=1)
    steps = np.arange(SMALL.num_prediction_steps) + 2
    pred = gt[:, None, steps] + rng.normal(0, draw(st.sampled_from([0.3, 2.0, 10.0])),
                                           (num, modes, len(steps), 2))
    return {"pred_xy_m": pred, "scores": rng.permutation(num * modes).reshape(num, modes) + 1.0,
            "gt_xy_m": gt, "gt_heading_rad": rng.uniform(-np.pi, np.pi, gt.shape[:2]),
            "gt_velocity_mps": rng.normal(0, 5, gt.shape),
            "gt_valid": rng.random(gt.shape[:2]) < 0.9,
            "object_type": rng.integers(1, 4, num)}


@settings(max_examples=40, deadline=None)
@given(_problems())
def test_map_lies_in_unit_interval_and_soft_map_is_not_lower(problem: dict) -> None:
    for bundle in womd_metrics(config=SMALL, **problem).values():
        assert 0.0 <= bundle.mean_average_precision <= bundle.soft_mean_average_precision + 1e-12
        assert bundle.soft_mean_average_precision <= 1.0
        assert 0.0 <= bundle.miss_rate <= 1.0


@settings(max_examples=40, deadline=None)
@given(_problems(), st.randoms(use_true_random=False))
def test_mode_order_does_not_matter_with_distinct_scores(problem: dict, random: object
                                                         ) -> None:
    order = list(range(problem["scores"].shape[1]))
    random.shuffle(order)  # type: ignore[attr-defined]
    shuffled = {**problem, "pred_xy_m": problem["pred_xy_m"][:, order],
                "scores": problem["scores"][:, order]}
    want = womd_metrics(config=SMALL, **problem)
    got = womd_metrics(config=SMALL, **shuffled)
    assert got.keys() == want.keys()
    for key, bundle in want.items():
        for field in ("min_ade_m", "min_fde_m", "miss_rate", "mean_average_precision",
                      "soft_mean_average_precision"):
            assert getattr(got[key], field) == pytest.approx(getattr(bundle, field)), field


@settings(max_examples=40, deadline=None)
@given(_problems())
def test_a_perfect_mode_gives_zero_min_ade_and_no_miss(problem: dict) -> None:
    perfect = problem["gt_xy_m"][:, None, np.arange(SMALL.num_prediction_steps) + 2]
    problem["pred_xy_m"] = np.concatenate([problem["pred_xy_m"][:, :5], perfect], axis=1)
    problem["scores"] = np.concatenate([problem["scores"][:, :5],
                                        np.zeros((len(perfect), 1))], axis=1)
    for bundle in womd_metrics(config=SMALL, **problem).values():
        assert bundle.min_ade_m == 0.0
        assert bundle.min_fde_m == 0.0
        assert bundle.miss_rate == 0.0
