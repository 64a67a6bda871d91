"""Forecasters that learn nothing: constant velocity, and a fan of constant turn rates.

Every table carries them, because a learned model that loses to them has learned nothing yet.
Both start from the focal agent's state at the last history step, in the focal frame (origin
at its position, x along its heading): its recorded velocity, or where a source records none
(all zeros while it moved) the last position difference over one step.

- :func:`constant_velocity_xy`: ``K = 1``, the velocity held for ``T`` steps.
- :func:`turn_rate_fan_xy`: ``K = F * Y`` modes, each a constant speed (the speed times one of
  ``F`` factors) on a constant turn rate (one of ``Y`` yaw rates), the exact arc of the
  constant-turn-rate-and-velocity model. :data:`FAN_GRID` lists the fans
  :func:`choose_fan` tries on a validation split.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TurnRateFan:
    """A fan of ``K = len(speed_factors) * len(yaw_rates_rad_s)`` constant-turn-rate modes.

    Attributes:
        speed_factors: Factors on the current speed, one per speed of the fan.
        yaw_rates_rad_s: Turn rates, rad/s (positive: to the left), one per arc.
        probs: ``K`` mode probabilities in (speed, yaw) row-major order, summing to 1
            (uniform where empty).
    """

    speed_factors: tuple[float, ...]
    yaw_rates_rad_s: tuple[float, ...]
    probs: tuple[float, ...] = ()

    @property
    def num_modes(self) -> int:
        """``K``."""
        return len(self.speed_factors) * len(self.yaw_rates_rad_s)

    def mode_probs(self) -> np.ndarray:
        """``[K]`` float64 probabilities."""
        if not self.probs:
            return np.full(self.num_modes, 1.0 / self.num_modes)
        return np.asarray(self.probs, np.float64)

    def label(self) -> str:
        """``speed x0.9/1.1, yaw -0.05/0/0.05 rad/s``."""
        speeds = "/".join(f"{f:g}" for f in self.speed_factors)
        yaws = "/".join(f"{y:g}" for y in self.yaw_rates_rad_s)
        return f"speed x{speeds}, yaw {yaws} rad/s"


def _fans() -> tuple[TurnRateFan, ...]:
    out = []
    for spread in (0.1, 0.2, 0.3):
        for yaw in (0.02, 0.05, 0.1, 0.2):
            out.append(TurnRateFan((1 - spread, 1 + spread), (-yaw, 0.0, yaw)))
            out.append(TurnRateFan((1 - spread, 1.0, 1 + spread), (-yaw, yaw)))
    return tuple(out)


#: The K = 6 fans tried on val: 2 speeds x 3 turn rates and 3 speeds x 2 turn rates.
FAN_GRID: tuple[TurnRateFan, ...] = _fans()
#: The fan used where no validation split is given to choose one (uniform probabilities).
DEFAULT_FAN = TurnRateFan((0.8, 1.2), (-0.05, 0.0, 0.05))


def start_state(history_xy_m: np.ndarray, history_valid: np.ndarray,
                velocity_mps: np.ndarray, sample_rate_hz: float) -> np.ndarray:
    """``[S, 2]`` the velocity each forecast starts from, m/s, in the frame of the inputs.

    Args:
        history_xy_m: ``[S, M, 2]`` focal positions, metres.
        history_valid: ``[S, M]`` bool.
        velocity_mps: ``[S, 2]`` recorded velocity at the last history step.
        sample_rate_hz: Steps per second.

    Returns:
        The recorded velocity, or the last position difference times the rate where the
        recorded one is zero (a source that records none) and the two last steps are valid.
    """
    velocity = np.asarray(velocity_mps, np.float64).copy()
    diff = (history_xy_m[:, -1] - history_xy_m[:, -2]) * sample_rate_hz
    usable = history_valid[:, -1] & history_valid[:, -2]
    missing = ~np.any(velocity != 0.0, axis=1) & usable
    velocity[missing] = diff[missing]
    return velocity


def turn_rate_arcs_xy(start_xy_m: np.ndarray, velocity_mps: np.ndarray, future_steps: int,
                      sample_rate_hz: float, speed_factors: Sequence[float],
                      yaw_rates_rad_s: Sequence[float]) -> np.ndarray:
    """``[S, F * Y, T, 2]`` constant-turn-rate arcs from each start.

    Args:
        start_xy_m: ``[S, 2]`` positions at the last history step, metres.
        velocity_mps: ``[S, 2]`` velocities there, m/s.
        future_steps: ``T``.
        sample_rate_hz: Steps per second.
        speed_factors: ``F`` factors on the speed.
        yaw_rates_rad_s: ``Y`` turn rates, rad/s.

    Returns:
        Positions at steps ``1 .. T`` after the start, mode ``f * Y + y`` for factor ``f`` and
        rate ``y``; the exact arc ``p + v/w (sin(h + w t) - sin h, cos h - cos(h + w t))``, the
        straight line where ``w = 0``.
    """
    t = np.arange(1, future_steps + 1, dtype=np.float64) / sample_rate_hz  # [T]
    speed = np.hypot(velocity_mps[:, 0], velocity_mps[:, 1])  # [S]
    heading = np.arctan2(velocity_mps[:, 1], velocity_mps[:, 0])  # [S]
    factors = np.asarray(speed_factors, np.float64)
    rates = np.asarray(yaw_rates_rad_s, np.float64)
    v = speed[:, None, None, None] * factors[None, :, None, None]  # [S, F, 1, 1]
    w = rates[None, None, :, None]  # [1, 1, Y, 1]
    h = heading[:, None, None, None]
    turned = h + w * t  # [S, 1, Y, T]
    safe_w = np.where(w == 0.0, 1.0, w)
    arc_x = np.where(w == 0.0, np.cos(h) * t, (np.sin(turned) - np.sin(h)) / safe_w)
    arc_y = np.where(w == 0.0, np.sin(h) * t, (np.cos(h) - np.cos(turned)) / safe_w)
    xy = np.stack([v * arc_x, v * arc_y], axis=-1)  # [S, F, Y, T, 2]
    count = len(factors) * len(rates)
    return start_xy_m[:, None, None, :] + xy.reshape(len(speed), count, future_steps, 2)


def constant_velocity_xy(start_xy_m: np.ndarray, velocity_mps: np.ndarray, future_steps: int,
                         sample_rate_hz: float) -> np.ndarray:
    """``[S, 1, T, 2]`` the start velocity held for ``T`` steps."""
    return turn_rate_arcs_xy(start_xy_m, velocity_mps, future_steps, sample_rate_hz,
                             (1.0,), (0.0,))


def turn_rate_fan_xy(start_xy_m: np.ndarray, velocity_mps: np.ndarray, future_steps: int,
                     sample_rate_hz: float, fan: TurnRateFan) -> tuple[np.ndarray, np.ndarray]:
    """``[S, K, T, 2]`` the fan's modes and ``[S, K]`` their probabilities."""
    xy = turn_rate_arcs_xy(start_xy_m, velocity_mps, future_steps, sample_rate_hz,
                           fan.speed_factors, fan.yaw_rates_rad_s)
    return xy, np.broadcast_to(fan.mode_probs(), xy.shape[:2]).copy()


def best_mode_frequencies(fde_m: np.ndarray, smoothing: float = 1.0) -> np.ndarray:
    """``[K]`` how often each mode is the best (lowest FDE), add-``smoothing`` normalised.

    Args:
        fde_m: ``[S, K]`` final displacement of every mode, metres.
        smoothing: Added to every count, so no mode gets probability 0.

    Returns:
        Probabilities summing to 1.
    """
    counts = np.bincount(np.argmin(fde_m, axis=1), minlength=fde_m.shape[1]).astype(np.float64)
    counts += smoothing
    return counts / counts.sum()
