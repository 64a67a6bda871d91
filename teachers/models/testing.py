"""Synthetic model batches for tests and benchmarks, in the exact form of the data layer.

Agents move with constant speed and turn rate at 10 Hz; lanes follow the focal agent's path
(with lateral offsets) or lie at random. Everything is expressed in the focal agent's frame at
the last step of the reference window, and the shifted window in that same frame.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from teachers.data.formats.scenario import OBJECT_TYPES

__all__ = ["make_synthetic_batch"]

_DT_S = 0.1


def _rollout(xy_m: np.ndarray, heading_rad: np.ndarray, speed_mps: np.ndarray,
             yaw_rate_radps: np.ndarray, steps: int) -> np.ndarray:
    """Constant speed and turn rate rollouts ``[S, steps, 2]`` starting at ``xy_m [S, 2]``."""
    heading = heading_rad[:, None] + yaw_rate_radps[:, None] * _DT_S * np.arange(steps)
    step = speed_mps[:, None, None] * _DT_S * np.stack([np.cos(heading), np.sin(heading)], -1)
    return xy_m[:, None, :] + np.concatenate(
        [np.zeros_like(step[:, :1]), np.cumsum(step[:, :-1], axis=1)], axis=1)


def make_synthetic_batch(batch_size: int, num_agents: int, num_lanes: int, M: int, T: int,
                         P: int, seed: int, shift_steps: int = 1) -> dict[str, Tensor]:
    """A random batch of scenes with the keys and dtypes of the data layer.

    Each item has 1..A valid agents (the focal agent first, always valid at every reference
    step; some others appear late), 1..L valid lanes and padding (all-False masks, zero xy).

    Args:
        batch_size: B.
        num_agents: A, agent slots (>= 1).
        num_lanes: L, lane slots (>= 1).
        M: History steps per window.
        T: Future steps.
        P: Points per lane.
        seed: Seed of the numpy generator; equal seeds give equal batches.
        shift_steps: s, steps the shifted window is ahead of the reference window.

    Returns:
        ``agent_xy_m [B, A, M, 2]``, ``agent_valid [B, A, M]``, ``agent_type [B, A]``,
        ``shift_agent_xy_m``, ``shift_agent_valid``, ``lane_xy_m [B, L, P, 2]``,
        ``lane_valid [B, L, P]``, ``lane_is_intersection [B, L]``, ``future_xy_m [B, T, 2]``,
        ``future_valid [B, T]``, ``shift_future_xy_m``, ``shift_future_valid``,
        ``sample_rate_hz [B]`` (10 Hz).
    """
    rng = np.random.default_rng(seed)
    a, s, steps = num_agents, shift_steps, M + shift_steps + T
    out = {
        "agent_xy_m": np.zeros((batch_size, a, M, 2), np.float32),
        "agent_valid": np.zeros((batch_size, a, M), bool),
        "agent_type": np.zeros((batch_size, a), np.int64),
        "shift_agent_xy_m": np.zeros((batch_size, a, M, 2), np.float32),
        "shift_agent_valid": np.zeros((batch_size, a, M), bool),
        "lane_xy_m": np.zeros((batch_size, num_lanes, P, 2), np.float32),
        "lane_valid": np.zeros((batch_size, num_lanes, P), bool),
        "lane_is_intersection": np.zeros((batch_size, num_lanes), bool),
        "future_xy_m": np.zeros((batch_size, T, 2), np.float32),
        "future_valid": np.ones((batch_size, T), bool),
        "shift_future_xy_m": np.zeros((batch_size, T, 2), np.float32),
        "shift_future_valid": np.ones((batch_size, T), bool),
        "sample_rate_hz": np.full(batch_size, 1.0 / _DT_S, np.float32),
    }
    for b in range(batch_size):
        n_agents = int(rng.integers(1, a + 1))
        start = np.concatenate([[[0.0, 0.0]], rng.uniform(-40, 40, (n_agents - 1, 2))])
        heading = np.concatenate([[0.0], rng.uniform(-np.pi, np.pi, n_agents - 1)])
        speed = np.concatenate([rng.uniform(2, 15, 1), rng.uniform(0, 12, n_agents - 1)])
        yaw_rate = rng.uniform(-0.3, 0.3, n_agents)
        xy = _rollout(start, heading, speed, yaw_rate, steps)
        # Frame of the focal agent at the reference window's last step, x along its heading.
        origin = xy[0, M - 1]
        d = xy[0, M - 1] - xy[0, M - 2]
        rot = np.arctan2(d[1], d[0])
        c, si = np.cos(rot), np.sin(rot)
        xy = (xy - origin) @ np.array([[c, -si], [si, c]])
        valid = np.ones((n_agents, steps), bool)
        # Some neighbours appear late in the history.
        late = rng.random(n_agents) < 0.3
        late[0] = False
        first = np.where(late, rng.integers(1, M, n_agents), 0)
        valid &= np.arange(steps)[None, :] >= first[:, None]
        out["agent_xy_m"][b, :n_agents] = np.where(valid[:, :M, None], xy[:, :M], 0.0)
        out["agent_valid"][b, :n_agents] = valid[:, :M]
        out["shift_agent_xy_m"][b, :n_agents] = np.where(valid[:, s:M + s, None],
                                                         xy[:, s:M + s], 0.0)
        out["shift_agent_valid"][b, :n_agents] = valid[:, s:M + s]
        out["agent_type"][b, :n_agents] = np.concatenate(
            [[0], rng.integers(0, len(OBJECT_TYPES), n_agents - 1)])
        out["future_xy_m"][b] = xy[0, M:M + T]
        out["shift_future_xy_m"][b] = xy[0, M + s:M + s + T]

        n_lanes = int(rng.integers(1, num_lanes + 1))
        focal_path = xy[0]
        for lane in range(n_lanes):
            if lane < max(1, n_lanes // 2):
                # Along the focal path, offset sideways by whole lane widths.
                offset = 3.5 * rng.integers(-2, 3)
                stride = max(1, (steps - 1) // (P - 1))
                begin = int(rng.integers(0, steps - stride * (P - 1)))
                pts = focal_path[begin:begin + stride * (P - 1) + 1:stride] + np.array([0, offset])
            else:
                pts = _rollout(rng.uniform(-50, 50, (1, 2)), rng.uniform(-np.pi, np.pi, 1),
                               rng.uniform(15, 25, 1), rng.uniform(-1, 1, 1), P)[0]
            out["lane_xy_m"][b, lane] = pts
            out["lane_valid"][b, lane] = True
            out["lane_is_intersection"][b, lane] = rng.random() < 0.2
    return {key: torch.from_numpy(value) for key, value in out.items()}
