"""Sampling-rate sanity: the time step a recording states, checked against its own motion.

A file's stated time step is trusted by every later stage (a "3 s" future is ``T`` steps), so a
wrong one silently stretches or squeezes every horizon. The check: for every pair of
consecutive valid steps of a moving track, the distance travelled divided by the mean of the
two recorded speeds is a time step; their median over the file is the implied time step. A
recording whose stated step is off from it by more than ``tolerance`` is refused, naming the
implied rate, unless the user overrides the time step.
"""

from __future__ import annotations

import numpy as np

from teachers.data.geometry import wrap_angle_rad
from teachers.errors import InvalidValueError

__all__ = ["DEFAULT_MIN_SPEED_MPS", "DEFAULT_TOLERANCE", "check_time_step",
           "implied_time_step_s"]

#: Steps slower than this are left out (position noise dominates a standing vehicle).
DEFAULT_MIN_SPEED_MPS = 2.0
#: Relative disagreement between stated and implied time step that is refused.
DEFAULT_TOLERANCE = 0.25
#: Fewer moving step pairs than this give no verdict.
_MIN_PAIRS = 20


def implied_time_step_s(xy_m: np.ndarray, valid: np.ndarray, speed_mps: np.ndarray,
                        min_speed_mps: float = DEFAULT_MIN_SPEED_MPS) -> float | None:
    """The time step implied by distance travelled against recorded speed.

    Args:
        xy_m: ``[A, W, 2]`` positions, metres.
        valid: ``[A, W]`` bool.
        speed_mps: ``[A, W]`` recorded speeds, m/s (magnitudes).
        min_speed_mps: Pairs whose mean speed is below this are ignored.

    Returns:
        Seconds, the median over moving consecutive valid step pairs, or None where fewer than
        20 such pairs exist.
    """
    both = valid[:, 1:] & valid[:, :-1]
    step_m = np.linalg.norm(np.diff(xy_m, axis=1), axis=-1)
    mean_speed = 0.5 * (np.abs(speed_mps[:, 1:]) + np.abs(speed_mps[:, :-1]))
    moving = both & (mean_speed >= min_speed_mps)
    if int(moving.sum()) < _MIN_PAIRS:
        return None
    return float(np.median(step_m[moving] / mean_speed[moving]))


def check_time_step(stated_s: float, implied_s: float | None, where: str,
                    tolerance: float = DEFAULT_TOLERANCE) -> None:
    """Refuse a stated time step that the motion contradicts.

    Args:
        stated_s: The recording's time step, seconds.
        implied_s: :func:`implied_time_step_s` of its tracks (None: no verdict, accepted).
        where: Names the file in the message.
        tolerance: Accepted relative disagreement.

    Raises:
        InvalidValueError: ``|implied / stated - 1| > tolerance``; the message gives both rates.
    """
    if implied_s is None:
        return
    if abs(implied_s / stated_s - 1.0) > tolerance:
        raise InvalidValueError(
            f"{where}: the stated time step {stated_s:g} s ({1.0 / stated_s:g} Hz) disagrees "
            f"with the recorded motion, which implies {implied_s:.3g} s ({1.0 / implied_s:.3g} "
            f"Hz: distance travelled per step over recorded speed, median of moving steps); "
            f"expected within {100 * tolerance:.0f}%. Pass --time-step-s to override it if "
            "the speeds, not the time step, are wrong")


def resample_tracks(xy_m: np.ndarray, heading_rad: np.ndarray, velocity_mps: np.ndarray,
                    valid: np.ndarray, dt_in_s: float, dt_out_s: float, where: str,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tracks sampled every ``dt_in_s`` seconds, resampled to every ``dt_out_s`` seconds.

    An integer ratio keeps every k-th step (no value is computed); another ratio above 1
    extrapolates from the last recorded step at or before each output time, by the step from
    the one before it (headings along the shorter arc; the recorded velocity where there is no
    earlier step), and keeps that step's velocity: nothing at an output time reads a later
    recording, so a window's history never depends on its future (interpolating would read
    up to one input step ahead). Valid where that recorded step is. A coarser recording
    (``dt_in_s > dt_out_s``) is refused: every output step in between would be invented.

    Args:
        xy_m: ``[A, W, 2]`` positions, metres.
        heading_rad: ``[A, W]`` radians.
        velocity_mps: ``[A, W, 2]`` m/s.
        valid: ``[A, W]`` bool.
        dt_in_s: The recording's time step, seconds.
        dt_out_s: The shard set's time step, seconds.
        where: Names the file in errors.

    Returns:
        ``(xy, heading, velocity, valid)`` on the output grid, step 0 at input step 0.

    Raises:
        InvalidValueError: The recording is coarser than the output rate.
    """
    ratio = dt_out_s / dt_in_s
    if abs(ratio - 1.0) < 1e-6:
        return xy_m, heading_rad, velocity_mps, valid
    if ratio < 1.0 - 1e-6:
        raise InvalidValueError(
            f"{where}: recorded at {1.0 / dt_in_s:g} Hz, below the shard rate "
            f"{1.0 / dt_out_s:g} Hz; resampling would invent every step in between. Import it "
            "at its own rate (--sample-rate-hz) instead")
    steps = xy_m.shape[1]
    if abs(ratio - round(ratio)) < 1e-6:
        k = int(round(ratio))
        return xy_m[:, ::k], heading_rad[:, ::k], velocity_mps[:, ::k], valid[:, ::k]
    t_out = np.arange(0.0, (steps - 1) + 1e-9, ratio)  # in input steps
    lo = np.floor(t_out + 1e-9).astype(int)
    prev = np.maximum(lo - 1, 0)
    frac = np.maximum(t_out - lo, 0.0)[None, :]
    ok = valid[:, lo]
    # Causal: an output time reads the recorded step at or before it (and the one before that),
    # never a later one, so nothing observed at the end of a history reads its future.
    has_prev = valid[:, prev] & (lo > 0)[None, :]
    step_xy = np.where(has_prev[..., None], xy_m[:, lo] - xy_m[:, prev],
                       velocity_mps[:, lo] * dt_in_s)
    xy = np.where(ok[..., None], xy_m[:, lo] + frac[..., None] * step_xy, 0.0)
    turn = np.where(has_prev, wrap_angle_rad(heading_rad[:, lo] - heading_rad[:, prev]), 0.0)
    heading = wrap_angle_rad(heading_rad[:, lo] + frac * turn)
    velocity = np.where(ok[..., None], velocity_mps[:, lo], 0.0)
    return xy, np.where(ok, heading, 0.0), velocity, ok
