"""The official Waymo Open Motion Dataset (WOMD) motion metrics, in numpy.

Implemented from the definitions of ``waymo_open_dataset/metrics/motion_metrics.cc`` and
``motion_metrics_utils.cc`` (copies under ``shared/reference/waymo-motion-metrics``): minADE,
minFDE, miss rate with velocity-scaled lateral/longitudinal thresholds, overlap rate, mAP and
soft mAP, bucketed by object type and measurement step.

Shapes: ``S`` predicted objects (one per scenario for the motion challenge), ``K`` modes (only
the first :attr:`WomdMetricsConfig.max_predictions` count, in the given order), ``A`` agents of
one joint prediction (``A = 1`` for the motion challenge: arrays without the ``A`` axis are
accepted by :func:`womd_metrics`), ``T`` prediction steps, ``T_all`` track steps.

Steps. The ground truth is the full track at ``track_steps_per_second`` (10 Hz):
``T_all = track_history_samples + 1 + track_future_samples`` (91), the current step being
``track_history_samples`` (10). Predictions are at ``prediction_steps_per_second`` (2 Hz) and
**do not include the current time**: prediction step ``i`` is track step
``(i + 1) * 10 / 2 + 10`` (:func:`prediction_to_track_step`), so the default ``T = 16``
predictions are the track steps 15, 20, ..., 90, i.e. 0.5, 1.0, ..., 8.0 s. A 10 Hz model
output ``[S, K, 80, 2]`` is subsampled with ``pred[:, :, 4::5]`` (:func:`subsample_prediction`).
The measurement steps 5, 9 and 15 are 3, 5 and 8 s.

Conventions that follow the official code and are worth knowing:

* minADE / minFDE / miss rate take the first ``max_predictions`` modes **in the given order**
  (not sorted by score); mAP sorts them by score (descending; ties keep the given order, the
  official ``std::sort`` leaves them unspecified).
* A joint mode is scored only if every agent's ground truth is valid (FDE, miss, mAP: at the
  measurement step; ADE: at one step or more up to it); an object with no scored mode gives
  no measurement (NaN here) and is left out of the means.
* The miss thresholds are scaled by the object's speed at the current step
  (:func:`speed_scale_factor`); the displacement is rotated into the frame of the **ground-truth
  heading at the measurement step**; lateral is the frame's y, longitudinal its x.
* mAP: each object adds its scored modes as samples (at most one true positive; later matches
  are false positives, or skipped for soft mAP) to the bucket of its ground-truth trajectory
  type (:func:`classify_track`, right U-turns binned with right turns); the AP of each bucket
  with samples is averaged (:func:`mean_average_precision`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from teachers.errors import ConfigError, MetricInputError


class WomdObjectType(enum.IntEnum):
    """``Track.ObjectType`` of ``scenario.proto``."""

    UNSET = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4


#: The object types the official breakdown reports (``config_util_py.py``), in its order.
REPORTED_OBJECT_TYPES = (WomdObjectType.VEHICLE, WomdObjectType.PEDESTRIAN,
                         WomdObjectType.CYCLIST)

#: Priority of an object type for a joint prediction: the highest among its agents wins.
_OBJECT_TYPE_PRIORITY = {WomdObjectType.UNSET: 0, WomdObjectType.OTHER: 1,
                         WomdObjectType.VEHICLE: 2, WomdObjectType.PEDESTRIAN: 3,
                         WomdObjectType.CYCLIST: 4}


class TrajectoryType(enum.IntEnum):
    """The trajectory-shape buckets of mAP (``TrajectoryType`` of ``motion_metrics_utils.h``)."""

    STATIONARY = 0
    STRAIGHT = 1
    STRAIGHT_LEFT = 2
    STRAIGHT_RIGHT = 3
    LEFT_U_TURN = 4
    LEFT_TURN = 5
    RIGHT_U_TURN = 6
    RIGHT_TURN = 7


NUM_TRAJECTORY_TYPES = len(TrajectoryType)
#: :func:`classify_track` of a track without a valid current state or later valid state.
UNCLASSIFIED = -1

#: Priority of a trajectory type for a joint prediction: the highest among its agents wins.
_TRAJECTORY_TYPE_PRIORITY = np.array([0, 1, 3, 2, 6, 5, 7, 4])  # indexed by TrajectoryType

# ClassifyTrack's parameters.
_MAX_SPEED_FOR_STATIONARY_MPS = 2.0
_MAX_DISPLACEMENT_FOR_STATIONARY_M = 3.0
_MAX_LATERAL_DISPLACEMENT_FOR_STRAIGHT_M = 2.5
_MIN_LONGITUDINAL_DISPLACEMENT_FOR_U_TURN_M = 0.0
_MAX_ABS_HEADING_DIFF_FOR_STRAIGHT_RAD = math.pi / 6.0


@dataclass(frozen=True)
class WomdStepConfig:
    """One measurement step (``MeasurementStepConfig``).

    Attributes:
        measurement_step: Prediction step the metrics are measured at, as if it were the last
            one; its time is ``(measurement_step + 1) / prediction_steps_per_second`` seconds.
        lateral_miss_threshold_m: Miss threshold across the ground-truth heading, metres
            (before speed scaling).
        longitudinal_miss_threshold_m: Miss threshold along the ground-truth heading, metres
            (before speed scaling).
    """

    measurement_step: int
    lateral_miss_threshold_m: float
    longitudinal_miss_threshold_m: float


#: The challenge's step configurations (``GetChallengeConfig``): 3, 5 and 8 s.
CHALLENGE_STEPS = (WomdStepConfig(5, 1.0, 2.0), WomdStepConfig(9, 1.8, 3.6),
                   WomdStepConfig(15, 3.0, 6.0))


@dataclass(frozen=True)
class WomdMetricsConfig:
    """``MotionMetricsConfig``; the defaults are the challenge's (``GetChallengeConfig``).

    Attributes:
        track_steps_per_second: Ground-truth sampling rate, Hz (an integer multiple of
            ``prediction_steps_per_second``).
        prediction_steps_per_second: Prediction sampling rate, Hz.
        track_history_samples: Track steps before the current one; the current step's index.
        track_future_samples: Track steps after the current one.
        speed_lower_bound_mps: Below this current speed the thresholds are scaled by
            ``speed_scale_lower``.
        speed_upper_bound_mps: Above this current speed they are scaled by
            ``speed_scale_upper``; linear in between.
        speed_scale_lower: Threshold scale of slow objects.
        speed_scale_upper: Threshold scale of fast objects.
        step_configurations: The measurement steps and their miss thresholds.
        max_predictions: Only the first this many modes count (the ``K`` of min-over-K).
    """

    track_steps_per_second: int = 10
    prediction_steps_per_second: int = 2
    track_history_samples: int = 10
    track_future_samples: int = 80
    speed_lower_bound_mps: float = 1.4
    speed_upper_bound_mps: float = 11.0
    speed_scale_lower: float = 0.5
    speed_scale_upper: float = 1.0
    step_configurations: tuple[WomdStepConfig, ...] = CHALLENGE_STEPS
    max_predictions: int = 6

    def __post_init__(self) -> None:
        """Refuse what ``ValidateConfig`` and ``SpeedScaleFactor`` refuse."""
        if self.prediction_steps_per_second < 1 or self.track_steps_per_second < 1:
            raise ConfigError(f"WOMD metrics: sampling rates must be >= 1 Hz, got track "
                              f"{self.track_steps_per_second}, prediction "
                              f"{self.prediction_steps_per_second}")
        if self.track_steps_per_second % self.prediction_steps_per_second:
            raise ConfigError(f"WOMD metrics: track_steps_per_second "
                              f"{self.track_steps_per_second} is not an integer multiple of "
                              f"prediction_steps_per_second {self.prediction_steps_per_second}")
        if self.speed_lower_bound_mps >= self.speed_upper_bound_mps:
            raise ConfigError(f"WOMD metrics: speed_upper_bound_mps {self.speed_upper_bound_mps}"
                              f" must exceed speed_lower_bound_mps {self.speed_lower_bound_mps}")
        if self.max_predictions < 1:
            raise ConfigError(f"WOMD metrics: max_predictions must be >= 1, got "
                              f"{self.max_predictions}")
        # stricter than ValidateConfig, which lets measurement_step == T index past the end
        for step in self.step_configurations:
            if not 0 <= step.measurement_step < self.num_prediction_steps:
                raise ConfigError(f"WOMD metrics: measurement_step {step.measurement_step} "
                                  f"outside [0, {self.num_prediction_steps - 1}]")

    @property
    def num_prediction_steps(self) -> int:
        """``T``: prediction steps per trajectory (16 by default)."""
        return (self.track_future_samples * self.prediction_steps_per_second
                // self.track_steps_per_second)

    @property
    def num_track_steps(self) -> int:
        """``T_all``: track steps per ground-truth track (91 by default)."""
        return self.track_history_samples + self.track_future_samples + 1

    @property
    def current_track_step(self) -> int:
        """Track step of the current (last observed) state (``CurrentTrackStep``)."""
        return self.track_history_samples

    def step_time_s(self, measurement_step: int) -> float:
        """Seconds after the current time of a prediction step (5 -> 3.0 by default)."""
        return (measurement_step + 1) / self.prediction_steps_per_second


def prediction_to_track_step(prediction_step: int | np.ndarray,
                             config: WomdMetricsConfig) -> int | np.ndarray:
    """Track step of a prediction step (``PredictionToTrackStep``): 0 -> 15 by default."""
    ratio = config.track_steps_per_second // config.prediction_steps_per_second
    return (prediction_step + 1) * ratio + config.current_track_step


def prediction_track_steps(config: WomdMetricsConfig) -> np.ndarray:
    """``[T]`` track step of every prediction step (15, 20, ..., 90 by default)."""
    return np.asarray(prediction_to_track_step(np.arange(config.num_prediction_steps), config))


def subsample_prediction(pred_xy_10hz: np.ndarray, config: WomdMetricsConfig) -> np.ndarray:
    """Subsample a track-rate prediction to the prediction rate.

    ``[..., track_future_samples, 2]`` (10 Hz, current time excluded) -> ``[..., T, 2]``
    (``pred[..., 4::5, :]`` by default: 0.5, 1.0, ..., 8.0 s).
    """
    ratio = config.track_steps_per_second // config.prediction_steps_per_second
    return pred_xy_10hz[..., ratio - 1::ratio, :][..., :config.num_prediction_steps, :]


def normalize_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``[-pi, pi)``, same shape."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def average_angle(angle_1_rad: np.ndarray, angle_2_rad: np.ndarray) -> np.ndarray:
    """Mean direction of two angles (``AverageAngle``), radians in ``[-pi, pi]``."""
    return np.arctan2(np.sin(angle_1_rad) + np.sin(angle_2_rad),
                      np.cos(angle_1_rad) + np.cos(angle_2_rad))


def _rotate(xy: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """``[..., 2]`` vectors rotated counter-clockwise by ``angle_rad [...]``."""
    cos, sin = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([cos * xy[..., 0] - sin * xy[..., 1],
                     sin * xy[..., 0] + cos * xy[..., 1]], axis=-1)


def classify_track(xy_m: np.ndarray, heading_rad: np.ndarray, velocity_mps: np.ndarray,
                   valid: np.ndarray, current_step: int) -> np.ndarray:
    """Ground-truth trajectory type of each track (``ClassifyTrack``).

    Compares the state at ``current_step`` with the last valid state after it: stationary if
    both speeds are under 2 m/s and the displacement under 3 m; else straight (lateral
    displacement under 2.5 m) or straight-left/right if the heading changed by less than 30
    degrees; else a right turn or right U-turn (lateral displacement < 0, U-turn if the
    longitudinal displacement is < 0), or the left ones.

    Args:
        xy_m: ``[N, T_all, 2]`` positions.
        heading_rad: ``[N, T_all]`` headings.
        velocity_mps: ``[N, T_all, 2]`` velocities.
        valid: ``[N, T_all]`` bool.
        current_step: The step classified from.

    Returns:
        ``[N]`` int64 :class:`TrajectoryType` values, :data:`UNCLASSIFIED` where the current
        state is invalid or no later state is valid.
    """
    valid = np.asarray(valid, dtype=bool)
    later = valid[:, current_step + 1:]
    has_end = later.any(axis=1) & valid[:, current_step]
    end = valid.shape[1] - 1 - np.argmax(later[:, ::-1], axis=1)  # last valid step
    rows = np.arange(valid.shape[0])
    delta = xy_m[rows, end].astype(np.float64) - xy_m[:, current_step]
    start_heading = heading_rad[:, current_step].astype(np.float64)
    heading_diff = normalize_angle(heading_rad[rows, end] - start_heading)
    local = _rotate(delta, -start_heading)
    dx, dy = local[:, 0], local[:, 1]
    max_speed = np.maximum(np.hypot(*velocity_mps[:, current_step].T),
                           np.hypot(*velocity_mps[rows, end].T))
    stationary = ((max_speed < _MAX_SPEED_FOR_STATIONARY_MPS)
                  & (np.hypot(dx, dy) < _MAX_DISPLACEMENT_FOR_STATIONARY_M))
    straightish = np.abs(heading_diff) < _MAX_ABS_HEADING_DIFF_FOR_STRAIGHT_RAD
    u_turn = dx < _MIN_LONGITUDINAL_DISPLACEMENT_FOR_U_TURN_M
    kind = np.select(
        [stationary,
         straightish & (np.abs(dy) < _MAX_LATERAL_DISPLACEMENT_FOR_STRAIGHT_M),
         straightish & (dy < 0), straightish, dy < 0],
        [TrajectoryType.STATIONARY, TrajectoryType.STRAIGHT, TrajectoryType.STRAIGHT_RIGHT,
         TrajectoryType.STRAIGHT_LEFT,
         np.where(u_turn, TrajectoryType.RIGHT_U_TURN, TrajectoryType.RIGHT_TURN)],
        np.where(u_turn, TrajectoryType.LEFT_U_TURN, TrajectoryType.LEFT_TURN))
    return np.where(has_end, kind, UNCLASSIFIED).astype(np.int64)


def speed_scale_factor(speed_mps: np.ndarray, config: WomdMetricsConfig) -> np.ndarray:
    """Miss-threshold scale of each object from its current speed (``SpeedScaleFactor``).

    Args:
        speed_mps: ``[...]`` speeds at the current step.
        config: The bounds and scales.

    Returns:
        ``[...]`` ``speed_scale_lower`` below ``speed_lower_bound_mps``, ``speed_scale_upper``
        above ``speed_upper_bound_mps``, linear in between.
    """
    fraction = ((np.asarray(speed_mps, dtype=np.float64) - config.speed_lower_bound_mps)
                / (config.speed_upper_bound_mps - config.speed_lower_bound_mps))
    return (config.speed_scale_lower
            + (config.speed_scale_upper - config.speed_scale_lower) * np.clip(fraction, 0, 1))


def _gt_at_predictions(gt: np.ndarray, config: WomdMetricsConfig) -> np.ndarray:
    """``[S, A, T_all, ...]`` -> ``[S, A, T, ...]`` at the prediction steps."""
    return gt[:, :, prediction_track_steps(config)]


def _first_modes(pred_xy: np.ndarray, config: WomdMetricsConfig) -> np.ndarray:
    return pred_xy[:, :config.max_predictions]


def min_ade(pred_xy_m: np.ndarray, gt_xy_m: np.ndarray, gt_valid: np.ndarray,
            measurement_step: int, config: WomdMetricsConfig) -> np.ndarray:
    """MinADE per object up to a measurement step (``ComputeMinAverageDisplacement``).

    Args:
        pred_xy_m: ``[S, K, A, T, 2]`` predictions at the prediction steps.
        gt_xy_m: ``[S, A, T_all, 2]`` ground-truth tracks.
        gt_valid: ``[S, A, T_all]`` bool.
        measurement_step: Last prediction step averaged over.
        config: Steps and ``max_predictions``.

    Returns:
        ``[S]`` the lowest, over the first ``max_predictions`` modes, of the mean over agents of
        the mean error over the valid steps ``0..measurement_step``; NaN where an agent has no
        valid step there.
    """
    pred = _first_modes(pred_xy_m, config)[..., :measurement_step + 1, :]
    gt = _gt_at_predictions(gt_xy_m, config)[:, None, :, :measurement_step + 1]
    ok = _gt_at_predictions(np.asarray(gt_valid, bool), config)[:, None, :,
                                                                  :measurement_step + 1]
    error = np.where(ok, np.linalg.norm(pred - gt, axis=-1), 0.0)  # [S, K, A, t]
    count = ok.sum(axis=-1)  # [S, 1, A]
    with np.errstate(invalid="ignore", divide="ignore"):
        joint = (error.sum(axis=-1) / count).mean(axis=-1)  # [S, K]
    return _nanmin(joint)


def min_fde(pred_xy_m: np.ndarray, gt_xy_m: np.ndarray, gt_valid: np.ndarray,
            measurement_step: int, config: WomdMetricsConfig) -> np.ndarray:
    """MinFDE per object at a measurement step (``ComputeMinAverageDisplacement``, final).

    Args:
        pred_xy_m: ``[S, K, A, T, 2]`` predictions at the prediction steps.
        gt_xy_m: ``[S, A, T_all, 2]`` ground-truth tracks.
        gt_valid: ``[S, A, T_all]`` bool.
        measurement_step: The prediction step measured.
        config: Steps and ``max_predictions``.

    Returns:
        ``[S]`` the lowest, over the first ``max_predictions`` modes, of the mean over agents of
        the error at the step; NaN where an agent's ground truth is invalid there.
    """
    track_step = int(prediction_to_track_step(measurement_step, config))
    pred = _first_modes(pred_xy_m, config)[..., measurement_step, :]  # [S, K, A, 2]
    error = np.linalg.norm(pred - gt_xy_m[:, None, :, track_step], axis=-1)
    ok = np.asarray(gt_valid, bool)[:, None, :, track_step]
    return _nanmin(np.where(ok, error, np.nan).mean(axis=-1))


def _nanmin(values: np.ndarray) -> np.ndarray:
    """``[S, K]`` -> ``[S]`` lowest non-NaN value, NaN where there is none."""
    filled = np.where(np.isnan(values), np.inf, values).min(axis=-1, initial=np.inf)
    return np.where(np.isinf(filled), np.nan, filled)


def mode_matches(pred_xy_m: np.ndarray, gt_xy_m: np.ndarray, gt_heading_rad: np.ndarray,
                 gt_velocity_mps: np.ndarray, gt_valid: np.ndarray, step: WomdStepConfig,
                 config: WomdMetricsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Whether each mode is within the speed-scaled miss thresholds (``IsMatch``).

    The displacement at the measurement step is rotated into the ground-truth heading's frame
    at that step and divided by the speed scale of the current speed; a joint mode matches if
    every agent is within both thresholds (``|lateral| <= lat``, ``|longitudinal| <= lon``).

    Args:
        pred_xy_m: ``[S, K, A, T, 2]`` predictions at the prediction steps.
        gt_xy_m: ``[S, A, T_all, 2]`` ground-truth tracks.
        gt_heading_rad: ``[S, A, T_all]``.
        gt_velocity_mps: ``[S, A, T_all, 2]``.
        gt_valid: ``[S, A, T_all]`` bool.
        step: Measurement step and thresholds.
        config: Steps, speed scaling and ``max_predictions``.

    Returns:
        ``(is_match [S, K], scored [S])``: ``scored`` is False where an agent's ground truth
        is invalid at the step (no mode can be scored; ``is_match`` is then False).
    """
    track_step = int(prediction_to_track_step(step.measurement_step, config))
    pred = _first_modes(pred_xy_m, config)[..., step.measurement_step, :]  # [S, K, A, 2]
    delta = pred - gt_xy_m[:, None, :, track_step]
    local = _rotate(delta, -np.asarray(gt_heading_rad)[:, None, :, track_step])
    current = np.asarray(gt_velocity_mps)[:, :, config.current_track_step]
    scale = speed_scale_factor(np.hypot(current[..., 0], current[..., 1]), config)[:, None]
    within = ((np.abs(local[..., 1]) / scale <= step.lateral_miss_threshold_m)
              & (np.abs(local[..., 0]) / scale <= step.longitudinal_miss_threshold_m))
    scored = np.asarray(np.asarray(gt_valid, bool)[:, :, track_step].all(axis=-1))
    return np.asarray(within.all(axis=-1)) & scored[:, None], scored


def miss(is_match: np.ndarray, scored: np.ndarray) -> np.ndarray:
    """Miss of each object (``ComputeMissRate``).

    Returns ``[S]``: 1.0 where no mode matches, 0.0 where one does, NaN where none is scored,
    from :func:`mode_matches`'s ``is_match [S, K]`` and ``scored [S]``.
    """
    return np.where(scored, (~is_match.any(axis=-1)).astype(np.float64), np.nan)


def joint_trajectory_type(trajectory_type: np.ndarray) -> np.ndarray:
    """``[S, A]`` :func:`classify_track` types -> ``[S]`` the bucket of each joint prediction.

    The highest-priority type among the classified agents (stationary < straight <
    straight-right < straight-left < right turn < left turn < left U-turn < right U-turn), a
    right U-turn binned as a right turn; :data:`UNCLASSIFIED` where no agent is classified.
    """
    trajectory_type = np.asarray(trajectory_type)
    priority = np.where(trajectory_type >= 0,
                        _TRAJECTORY_TYPE_PRIORITY[np.maximum(trajectory_type, 0)], -1)
    best = np.take_along_axis(trajectory_type, priority.argmax(axis=-1)[:, None], -1)[:, 0]
    best = np.where(best == TrajectoryType.RIGHT_U_TURN, TrajectoryType.RIGHT_TURN, best)
    return np.where((trajectory_type >= 0).any(axis=-1), best, UNCLASSIFIED)


def joint_object_type(object_type: np.ndarray) -> np.ndarray:
    """Object type of each joint prediction (``ComputeAllMetrics``).

    ``[S, A]`` :class:`WomdObjectType` values -> ``[S]`` the highest priority one
    (unset < other < vehicle < pedestrian < cyclist).

    Raises:
        MetricInputError: A value is not a :class:`WomdObjectType`.
    """
    object_type = np.asarray(object_type)
    known = np.isin(object_type, list(_OBJECT_TYPE_PRIORITY))
    if not known.all():
        raise MetricInputError(f"WOMD metrics: object types {np.unique(object_type[~known])} "
                               f"are not Track.ObjectType values 0..4")
    table = np.zeros(max(_OBJECT_TYPE_PRIORITY) + 1, dtype=np.int64)
    for kind, rank in _OBJECT_TYPE_PRIORITY.items():
        table[kind] = rank
    index = table[object_type].argmax(axis=-1)
    return np.take_along_axis(object_type, index[:, None], -1)[:, 0]


@dataclass(frozen=True)
class PrecisionSamples:
    """The mAP samples of a set of objects (``MeanAveragePrecisionStats``).

    Attributes:
        confidence: ``[N]`` score of each sample (one scored mode of one object).
        true_positive: ``[N]`` bool.
        bucket: ``[N]`` :class:`TrajectoryType` of the sample's object.
        num_trajectories: ``[8]`` objects with at least one scored mode, per bucket (the
            possible true positives).
    """

    confidence: np.ndarray
    true_positive: np.ndarray
    bucket: np.ndarray
    num_trajectories: np.ndarray


def precision_samples(is_match: np.ndarray, scored: np.ndarray, scores: np.ndarray,
                      trajectory_type: np.ndarray, *, soft: bool,
                      config: WomdMetricsConfig) -> PrecisionSamples:
    """The mAP samples of each object (``ComputeMeanAveragePrecision`` per prediction).

    The first ``max_predictions`` modes, sorted by descending score (ties keep the given
    order), each give a sample; only the first match is a true positive: later matches are
    false positives, or (``soft``) not samples at all.

    Args:
        is_match: ``[S, K]`` from :func:`mode_matches`.
        scored: ``[S]`` from :func:`mode_matches`.
        scores: ``[S, K]`` mode confidences (need not be normalized).
        trajectory_type: ``[S]`` bucket of each object (:func:`joint_trajectory_type`);
            unclassified objects give no sample.
        soft: Soft mAP (later matches skipped).
        config: ``max_predictions``.

    Returns:
        The samples of all objects, object-major then by descending score.
    """
    scores = np.asarray(scores, dtype=np.float64)[:, :config.max_predictions]
    is_match = np.asarray(is_match, bool)[:, :scores.shape[1]]
    order = np.argsort(-scores, axis=1, kind="stable")
    conf = np.take_along_axis(scores, order, 1)
    match = np.take_along_axis(is_match, order, 1)
    earlier_match = np.cumsum(match, axis=1) - match > 0
    take = (scored & (trajectory_type >= 0))[:, None] & np.ones_like(match)
    if soft:
        take &= ~(match & earlier_match)
    bucket = np.broadcast_to(np.asarray(trajectory_type)[:, None], match.shape)
    counted = scored & (trajectory_type >= 0)
    return PrecisionSamples(
        confidence=conf[take], true_positive=(match & ~earlier_match)[take],
        bucket=bucket[take].astype(np.int64),
        num_trajectories=np.bincount(np.asarray(trajectory_type)[counted],
                                     minlength=NUM_TRAJECTORY_TYPES))


def pr_curve(confidence: np.ndarray, true_positive: np.ndarray,
             total_gt_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Precision and recall after each sample (``ComputePrCurve``).

    Samples are sorted by descending confidence, false positives first among equal ones.

    Args:
        confidence: ``[N]`` sample confidences.
        true_positive: ``[N]`` bool.
        total_gt_count: Possible true positives (> 0).

    Returns:
        ``(precision [N], recall [N])`` in the sorted order.
    """
    true_positive = np.asarray(true_positive, bool)
    order = np.lexsort((true_positive, -np.asarray(confidence, dtype=np.float64)))
    positives = np.cumsum(true_positive[order])
    return positives / np.arange(1, len(order) + 1), positives / total_gt_count


def average_precision(confidence: np.ndarray, true_positive: np.ndarray,
                      total_gt_count: int) -> float:
    """Average precision of one bucket (``ComputeMeanAveragePrecision``).

    The area under the precision envelope of :func:`pr_curve` (VOC all-point):
    ``sum_i (r_i - r_{i-1}) max_{j >= i} p_j``; 0 without samples.
    """
    if len(confidence) == 0:
        return 0.0
    precision, recall = pr_curve(confidence, true_positive, total_gt_count)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    return float(np.sum(np.diff(recall, prepend=0.0) * envelope))


def mean_average_precision(samples: PrecisionSamples) -> float:
    """Mean of :func:`average_precision` over the buckets with samples (``ComputeMapMetric``).

    0 when no bucket has samples.
    """
    values = [average_precision(samples.confidence[samples.bucket == kind],
                                samples.true_positive[samples.bucket == kind],
                                int(samples.num_trajectories[kind]))
              for kind in range(NUM_TRAJECTORY_TYPES) if (samples.bucket == kind).any()]
    return float(np.mean(values)) if values else 0.0


def predicted_headings(pred_xy_m: np.ndarray) -> np.ndarray:
    """Heading of each predicted box (``PredictionToPolygon``).

    ``[..., T, 2]`` -> ``[..., T]`` radians: the direction to the next point at the first
    step, from the previous at the last, the :func:`average_angle` of both in between
    (``T >= 2``).
    """
    step = np.diff(pred_xy_m, axis=-2)
    angle = np.arctan2(step[..., 1], step[..., 0])  # [..., T-1]
    middle = average_angle(angle[..., 1:], angle[..., :-1])
    return np.concatenate([angle[..., :1], middle, angle[..., -1:]], axis=-1)


def box_corners(center_xy: np.ndarray, heading_rad: np.ndarray, length_m: np.ndarray,
             width_m: np.ndarray) -> np.ndarray:
    """Corners of oriented boxes (``Box2d``).

    Returns ``[..., 4, 2]`` for boxes centred at ``center_xy [..., 2]`` with their length along
    ``heading_rad [...]``; a negative size counts as its absolute value.
    """
    half = np.stack([np.abs(length_m), np.abs(width_m)], axis=-1)[..., None, :] / 2
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    local = half * signs  # [..., 4, 2]
    return _rotate(local, np.asarray(heading_rad)[..., None]) + center_xy[..., None, :]


def boxes_overlap(center_a_xy: np.ndarray, heading_a_rad: np.ndarray, length_a_m: np.ndarray,
                  width_a_m: np.ndarray, center_b_xy: np.ndarray, heading_b_rad: np.ndarray,
                  length_b_m: np.ndarray, width_b_m: np.ndarray) -> np.ndarray:
    """Whether two oriented boxes intersect with positive area (separating axes).

    All arguments broadcast (centres ``[..., 2]``, the rest ``[...]``); returns ``[...]`` bool.
    Boxes that only touch, or of zero area, do not overlap.
    """
    corners_a = box_corners(center_a_xy, heading_a_rad, length_a_m, width_a_m)
    corners_b = box_corners(center_b_xy, heading_b_rad, length_b_m, width_b_m)
    corners_a, corners_b = np.broadcast_arrays(corners_a, corners_b)
    headings = np.broadcast_arrays(np.asarray(heading_a_rad, np.float64),
                                   np.asarray(heading_b_rad, np.float64))
    overlap = np.ones(corners_a.shape[:-2], dtype=bool)
    for heading in headings:
        for angle in (heading, heading + np.pi / 2):
            axis = np.stack([np.cos(angle), np.sin(angle)], axis=-1)[..., None, :]
            proj_a = (corners_a * axis).sum(-1)
            proj_b = (corners_b * axis).sum(-1)
            gap = (np.minimum(proj_a.max(-1), proj_b.max(-1))
                   - np.maximum(proj_a.min(-1), proj_b.min(-1)))
            # a sliver of rounding error is a touch, not an overlap
            overlap &= gap > 1e-9 * (1 + np.abs(proj_a).max(-1))
    return overlap


def overlaps(pred_xy_m: np.ndarray, scores: np.ndarray, focal_index: np.ndarray,
             agents_xy_m: np.ndarray, agents_heading_rad: np.ndarray,
             agents_length_m: np.ndarray, agents_width_m: np.ndarray,
             agents_valid: np.ndarray, measurement_step: int,
             config: WomdMetricsConfig, block_size: int = 256) -> np.ndarray:
    """Whether the most confident mode overlaps another object (``ComputeOverlapRate``).

    The box of each predicted agent (heading from :func:`predicted_headings`, the agent's own
    ground-truth length and width at the same track step) is tested at every prediction step
    up to ``measurement_step`` against the ground-truth box of every other object valid at
    the current step and at that step.

    Args:
        pred_xy_m: ``[S, K, A, T, 2]`` predictions at the prediction steps.
        scores: ``[S, K]`` mode confidences; the highest of the first ``max_predictions`` (after
            the official normalization by their sum) is tested.
        focal_index: ``[S, A]`` index of each predicted agent among the ``N`` objects.
        agents_xy_m: ``[S, N, T_all, 2]`` every object of the scenario.
        agents_heading_rad: ``[S, N, T_all]``.
        agents_length_m: ``[S, N, T_all]``.
        agents_width_m: ``[S, N, T_all]``.
        agents_valid: ``[S, N, T_all]`` bool.
        measurement_step: Last prediction step tested.
        config: Steps and ``max_predictions``.
        block_size: Objects tested at once (the same result for any; it bounds the
            ``[block, A, N, T, 4, 2]`` corner arrays).

    Returns:
        ``[S]`` bool (one measurement per object, never missing).
    """
    if block_size < 1:
        raise MetricInputError(f"WOMD overlaps: block_size must be >= 1, got {block_size}")
    arrays = [np.asarray(a) for a in (pred_xy_m, scores, focal_index, agents_xy_m,
                                      agents_heading_rad, agents_length_m, agents_width_m,
                                      agents_valid)]
    blocks = [_overlaps_block([a[lo:lo + block_size] for a in arrays], measurement_step, config)
              for lo in range(0, len(arrays[1]), block_size)]
    return np.concatenate(blocks) if blocks else np.zeros(0, dtype=bool)


def _overlaps_block(arrays: list[np.ndarray], measurement_step: int,
                    config: WomdMetricsConfig) -> np.ndarray:
    """:func:`overlaps` of one block of objects, all at once (its arrays, in its order)."""
    (pred_xy_m, scores, focal_index, agents_xy_m, agents_heading_rad, agents_length_m,
     agents_width_m, agents_valid) = arrays
    scores = np.asarray(scores, dtype=np.float64)[:, :config.max_predictions]
    total = scores.sum(axis=1, keepdims=True)
    normalized = np.where(total == 0, 1.0, scores / np.where(total == 0, 1.0, total))
    top = normalized.argmax(axis=1)
    rows = np.arange(len(top))
    pred = np.asarray(pred_xy_m, dtype=np.float64)[rows, top]  # [S, A, T, 2]
    if pred.shape[-2] < 2:
        return np.zeros(len(top), dtype=bool)
    heading = predicted_headings(pred)[..., :measurement_step + 1]  # [S, A, t]
    center = pred[..., :measurement_step + 1, :]
    track_steps = prediction_track_steps(config)[:measurement_step + 1]
    focal = np.asarray(focal_index)
    length = agents_length_m[rows[:, None], focal][..., track_steps]  # [S, A, t]
    width = agents_width_m[rows[:, None], focal][..., track_steps]
    valid = np.asarray(agents_valid, bool)
    others = (valid[:, :, config.current_track_step][:, None, :, None]
              & valid[:, None, :, track_steps])  # [S, 1, N, t]
    num_objects = valid.shape[1]
    others = others & (np.arange(num_objects)[None, None, :, None] != focal[:, :, None, None])
    hit = boxes_overlap(
        center[:, :, None], heading[:, :, None], length[:, :, None], width[:, :, None],
        agents_xy_m[:, None, :, track_steps], agents_heading_rad[:, None, :, track_steps],
        agents_length_m[:, None, :, track_steps], agents_width_m[:, None, :, track_steps])
    return (hit & others).any(axis=(1, 2, 3))


@dataclass(frozen=True)
class WomdBundle:
    """The metrics of one object type at one measurement step (``MotionMetricsBundle``).

    Attributes:
        object_type: The bucket's :class:`WomdObjectType`.
        measurement_step: Prediction step measured.
        time_s: Its time after the current one, seconds.
        min_ade_m: Mean minADE over objects with a measurement (0 if none, as officially).
        min_fde_m: Mean minFDE, likewise.
        miss_rate: Share of measured objects with no matching mode.
        overlap_rate: Share of objects whose top mode overlaps another object (NaN when
            the other objects' boxes were not given).
        mean_average_precision: mAP over the trajectory-type buckets.
        soft_mean_average_precision: Soft mAP.
        num_objects: Objects of this type.
    """

    object_type: WomdObjectType
    measurement_step: int
    time_s: float
    min_ade_m: float
    min_fde_m: float
    miss_rate: float
    overlap_rate: float
    mean_average_precision: float
    soft_mean_average_precision: float
    num_objects: int


@dataclass(frozen=True)
class WomdScene:
    """Every object of each scenario, for the overlap rate (optional in :func:`womd_metrics`).

    Attributes:
        focal_index: ``[S, A]`` index of each predicted agent among the ``N`` objects.
        xy_m: ``[S, N, T_all, 2]``.
        heading_rad: ``[S, N, T_all]``.
        length_m: ``[S, N, T_all]`` box lengths.
        width_m: ``[S, N, T_all]`` box widths.
        valid: ``[S, N, T_all]`` bool.
    """

    focal_index: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    valid: np.ndarray


def _mean(values: np.ndarray) -> float:
    """Mean of the non-NaN values, 0 if none (``Accumulator::Mean``)."""
    kept = values[~np.isnan(values)]
    return float(kept.mean()) if kept.size else 0.0


def _with_agent_axis(array: np.ndarray, ndim_joint: int) -> np.ndarray:
    array = np.asarray(array)
    return array if array.ndim == ndim_joint else np.expand_dims(array, 1 if ndim_joint != 5
                                                                 else 2)


def womd_metrics(pred_xy_m: np.ndarray, scores: np.ndarray, gt_xy_m: np.ndarray,
                 gt_heading_rad: np.ndarray, gt_velocity_mps: np.ndarray, gt_valid: np.ndarray,
                 object_type: np.ndarray, config: WomdMetricsConfig | None = None,
                 scene: WomdScene | None = None) -> dict[tuple[int, int], WomdBundle]:
    """The official metrics per object type and measurement step (``ComputeMotionMetrics``).

    Args:
        pred_xy_m: ``[S, K, T, 2]`` (or joint ``[S, K, A, T, 2]``) predictions at the
            prediction steps (:func:`subsample_prediction` for 10 Hz outputs).
        scores: ``[S, K]`` mode confidences.
        gt_xy_m: ``[S, T_all, 2]`` (or ``[S, A, T_all, 2]``) full ground-truth tracks,
            history included.
        gt_heading_rad: ``[S, T_all]`` (or ``[S, A, T_all]``).
        gt_velocity_mps: ``[S, T_all, 2]`` (or ``[S, A, T_all, 2]``).
        gt_valid: ``[S, T_all]`` (or ``[S, A, T_all]``) bool.
        object_type: ``[S]`` (or ``[S, A]``) :class:`WomdObjectType` values.
        config: Defaults to the challenge's.
        scene: Every object's boxes, for the overlap rate (NaN without).

    Returns:
        ``{(object_type, measurement_step): bundle}`` for the object types present.

    Raises:
        MetricInputError: Shapes disagree with each other or with the config.
    """
    config = config or WomdMetricsConfig()
    pred = _with_agent_axis(np.asarray(pred_xy_m, dtype=np.float64), 5)
    gt_xy = _with_agent_axis(np.asarray(gt_xy_m, dtype=np.float64), 4)
    heading = _with_agent_axis(gt_heading_rad, 3)
    velocity = _with_agent_axis(gt_velocity_mps, 4)
    valid = _with_agent_axis(gt_valid, 3).astype(bool)
    types = _with_agent_axis(object_type, 2)
    _check_shapes(pred, np.asarray(scores), gt_xy, heading, velocity, valid, types, config)
    bucket = joint_object_type(types)
    trajectory_type = joint_trajectory_type(np.stack(
        [classify_track(gt_xy[:, a], heading[:, a], velocity[:, a], valid[:, a],
                        config.current_track_step) for a in range(gt_xy.shape[1])], axis=1))
    result: dict[tuple[int, int], WomdBundle] = {}
    for step in config.step_configurations:
        ade = min_ade(pred, gt_xy, valid, step.measurement_step, config)
        fde = min_fde(pred, gt_xy, valid, step.measurement_step, config)
        match, scored = mode_matches(pred, gt_xy, heading, velocity, valid, step, config)
        missed = miss(match, scored)
        overlap = (np.full(len(bucket), np.nan) if scene is None else overlaps(
            pred, scores, scene.focal_index, scene.xy_m, scene.heading_rad, scene.length_m,
            scene.width_m, scene.valid, step.measurement_step, config).astype(np.float64))
        for kind in np.unique(bucket):
            rows = bucket == kind
            maps = [mean_average_precision(precision_samples(
                match[rows], scored[rows], np.asarray(scores)[rows], trajectory_type[rows],
                soft=soft, config=config)) for soft in (False, True)]
            result[int(kind), step.measurement_step] = WomdBundle(
                object_type=WomdObjectType(int(kind)), measurement_step=step.measurement_step,
                time_s=config.step_time_s(step.measurement_step), min_ade_m=_mean(ade[rows]),
                min_fde_m=_mean(fde[rows]), miss_rate=_mean(missed[rows]),
                overlap_rate=(float(overlap[rows].mean()) if scene is not None else math.nan),
                mean_average_precision=maps[0], soft_mean_average_precision=maps[1],
                num_objects=int(rows.sum()))
    return result


def _check_shapes(pred: np.ndarray, scores: np.ndarray, gt_xy: np.ndarray, heading: np.ndarray,
                  velocity: np.ndarray, valid: np.ndarray, types: np.ndarray,
                  config: WomdMetricsConfig) -> None:
    """Raise :class:`MetricInputError` naming the first disagreeing array."""
    if pred.ndim != 5 or gt_xy.ndim != 4:
        raise MetricInputError(f"WOMD metrics: pred_xy_m must be [S, K, T, 2] or "
                               f"[S, K, A, T, 2] and gt_xy_m [S, T_all, 2] or "
                               f"[S, A, T_all, 2], got {pred.shape} and {gt_xy.shape}")
    num, modes = pred.shape[:2]
    agents = gt_xy.shape[1]  # the tracks decide, the predictions must follow
    expected = {
        "pred_xy_m": (pred.shape, (num, modes, agents, config.num_prediction_steps, 2)),
        "scores": (scores.shape, (num, modes)),
        "gt_xy_m": (gt_xy.shape, (num, agents, config.num_track_steps, 2)),
        "gt_heading_rad": (heading.shape, (num, agents, config.num_track_steps)),
        "gt_velocity_mps": (velocity.shape, (num, agents, config.num_track_steps, 2)),
        "gt_valid": (valid.shape, (num, agents, config.num_track_steps)),
        "object_type": (types.shape, (num, agents)),
    }
    for name, (actual, wanted) in expected.items():
        if tuple(actual) != wanted:
            raise MetricInputError(f"WOMD metrics: {name} has shape {tuple(actual)}, expected "
                                   f"{wanted} ([S, K, A, T, 2] predictions at "
                                   f"{config.prediction_steps_per_second} Hz, "
                                   f"T_all = {config.num_track_steps} track steps)")
