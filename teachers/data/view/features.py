"""Model-facing view of a scenario: agent-centric frame, nearby lanes, padding and masks.

The *reference window* of a scenario ends at its last observed step ``e = history_steps - 1``:
history steps ``e-M+1 .. e`` and future steps ``e+1 .. e+T``. The *shifted window* (the temporal
consistency input of the paper, history frames 1+s..M+s) ends at ``e + s``. Both are expressed in
the frame of the reference window — origin at the focal agent's position at step ``e``, x axis
along its heading — so the lanes are identical for both windows and a model can encode the map
once for the pair.

Per scenario, :func:`scenario_features` returns arrays (``A`` = ``max_agents``, ``L`` =
``max_lanes``, ``P`` = ``lane_points``)::

    agent_xy_m            [A, M, 2] float32   history; index 0 is the focal agent
    agent_valid           [A, M]    bool
    agent_type            [A]       int64     index into OBJECT_TYPES
    shift_agent_xy_m      [A, M, 2] float32   history of the window shifted by s (same frame)
    shift_agent_valid     [A, M]    bool
    lane_xy_m             [L, P, 2] float32   lane pieces of <= lane_piece_m, P points each
    lane_valid            [L, P]    bool
    lane_is_intersection  [L]       bool
    future_xy_m           [T, 2]    float32   focal ground truth of the reference window
    future_valid          [T]       bool
    shift_future_xy_m     [T, 2]    float32   focal ground truth of the shifted window
    shift_future_valid    [T]       bool
    origin_xy_m           [2]       float64   frame origin in the source frame
    rotation_rad          []        float64   frame x axis angle in the source frame
    sample_rate_hz        []        float32   the scenario's steps per second (dt = 1 / it)
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from teachers.data.formats.scenario import OBJECT_TYPE_INDEX, Scenario
from teachers.errors import ConfigError, InvalidValueError, TrackTooShortError

#: Most agent steps (``max_agents x (M + T + s)``) and lane points (``max_lanes x P``) one
#: scenario's features may hold: a config over it (one in a shared checkpoint) would have the
#: feature store allocate terabytes before anything else failed. Defaults: 1,632 and 640.
MAX_FEATURE_CELLS = 1_000_000


@dataclass(frozen=True)
class FeatureConfig:
    """How scenarios become model inputs.

    Attributes:
        history_steps: M, observed steps fed to the model (<= the scenario's history).
        future_steps: T, steps to predict (<= the scenario's future).
        shift_steps: s, frames the temporal-consistency window is shifted by (0: none).
        max_agents: Agents kept, nearest first (the focal agent always first).
        agent_radius_m: Agents farther than this from the focal agent at step e are dropped.
        max_lanes: Lane pieces kept, nearest first.
        lane_radius_m: Lane pieces with no point within this radius are dropped.
        lane_points: P, points per lane piece (resampled evenly along arc length).
        lane_piece_m: Lanes are cut into pieces of at most this arc length.
    """

    history_steps: int = 20
    future_steps: int = 30
    shift_steps: int = 1
    max_agents: int = 32
    agent_radius_m: float = 60.0
    max_lanes: int = 64
    lane_radius_m: float = 60.0
    lane_points: int = 10
    lane_piece_m: float = 20.0

    def __post_init__(self) -> None:
        checks = {
            "history_steps": self.history_steps >= 2,
            "future_steps": self.future_steps >= 1,
            "shift_steps": self.shift_steps >= 0,
            "max_agents": self.max_agents >= 1,
            "agent_radius_m": self.agent_radius_m > 0,
            "max_lanes": self.max_lanes >= 1,
            "lane_radius_m": self.lane_radius_m > 0,
            "lane_points": self.lane_points >= 2,
            "lane_piece_m": self.lane_piece_m > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"FeatureConfig.{name}={getattr(self, name)!r} is out of range")
        sizes = {"max_agents x (history_steps + future_steps + shift_steps)":
                 self.max_agents * (self.history_steps + self.future_steps + self.shift_steps),
                 "max_lanes x lane_points": self.max_lanes * self.lane_points}
        for what, cells in sizes.items():
            if cells > MAX_FEATURE_CELLS:
                raise ConfigError(f"FeatureConfig: {what} = {cells:,} per scenario, expected at "
                                  f"most {MAX_FEATURE_CELLS:,} (the feature store allocates it "
                                  "for every scenario)")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields."""
        return asdict(self)

    @staticmethod
    def from_dict(values: dict[str, Any]) -> FeatureConfig:
        """Build from a dict, rejecting unknown keys with a :class:`ConfigError`."""
        known = set(FeatureConfig.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown feature config keys {unknown}; expected some of "
                              f"{sorted(known)}")
        return FeatureConfig(**values)


def rotation_matrix(angle_rad: float) -> np.ndarray:
    """``[2, 2]`` matrix rotating column vectors by ``angle_rad`` counter-clockwise."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def to_frame(xy_m: np.ndarray, origin_xy_m: np.ndarray, rotation_rad: float) -> np.ndarray:
    """Source-frame points ``[..., 2]`` into the frame at ``origin`` rotated by ``rotation``."""
    return (xy_m - origin_xy_m) @ rotation_matrix(rotation_rad)


def to_source(xy_m: np.ndarray, origin_xy_m: np.ndarray, rotation_rad: float) -> np.ndarray:
    """Inverse of :func:`to_frame`: frame points ``[..., 2]`` back to the source frame."""
    return xy_m @ rotation_matrix(rotation_rad).T + origin_xy_m


@functools.cache
def _unit_steps(num_points: int) -> np.ndarray:
    """``np.linspace(0, 1, num_points)``, made once per count (read-only)."""
    steps = np.linspace(0, 1, num_points)
    steps.flags.writeable = False
    return steps


def cut_polyline(line_m: np.ndarray, piece_m: float, num_points: int) -> np.ndarray:
    """Cut a polyline into pieces of at most ``piece_m`` arc length, ``num_points`` each.

    Returns:
        ``[L, num_points, 2]`` float64 pieces in travel order.
    """
    # the same operations, value for value, as np.stack of two np.interp over a fresh
    # linspace: the unit steps are made once and the two coordinates written in place
    # (scenario features are this loop for most of their time)
    seg = np.linalg.norm(np.diff(line_m, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n_pieces = max(1, int(np.ceil(arc[-1] / piece_m)))
    bounds = np.linspace(0.0, arc[-1], n_pieces + 1)
    t = bounds[:-1, None] + (bounds[1:] - bounds[:-1])[:, None] * _unit_steps(num_points)
    out = np.empty((*t.shape, 2))
    out[..., 0] = np.interp(t, arc, line_m[:, 0])
    out[..., 1] = np.interp(t, arc, line_m[:, 1])
    return out


def _window(scenario: Scenario, values: np.ndarray, start: int, length: int) -> np.ndarray:
    """Steps ``start .. start+length-1`` of ``values [A, S, ...]``, zero outside the track."""
    out = np.zeros((values.shape[0], length, *values.shape[2:]), values.dtype)
    lo, hi = max(start, 0), min(start + length, scenario.num_steps)
    if hi > lo:
        out[:, lo - start:hi - start] = values[:, lo:hi]
    return out


def scenario_features(scenario: Scenario, cfg: FeatureConfig) -> dict[str, np.ndarray]:
    """Arrays of one scenario's reference and shifted windows (see the module docstring).

    Raises:
        TrackTooShortError: The scenario has fewer history or future steps than ``cfg`` needs.
        InvalidValueError: Its sample rate is not finite and positive (velocities divide by
            the step's duration).
    """
    m, t, s = cfg.history_steps, cfg.future_steps, cfg.shift_steps
    where = f"{scenario.source_file}: scenario {scenario.scenario_id}"
    if not (np.isfinite(scenario.sample_rate_hz) and scenario.sample_rate_hz > 0):
        raise InvalidValueError(f"{where}: sample_rate_hz={scenario.sample_rate_hz!r}, "
                                "expected a finite rate > 0")
    if m > scenario.history_steps or t > scenario.future_steps:
        raise TrackTooShortError(f"{where}: has M={scenario.history_steps}, "
                                 f"T={scenario.future_steps}; features need M={m}, T={t}")
    e = scenario.history_steps - 1
    f = scenario.focal_index
    origin = scenario.xy_m[f, e].astype(np.float64)
    rotation = float(scenario.heading_rad[f, e])

    xy = to_frame(scenario.xy_m, origin, rotation).astype(np.float32)
    hist_xy = _window(scenario, xy, e - m + 1, m)
    hist_valid = _window(scenario, scenario.valid, e - m + 1, m)
    shift_xy = _window(scenario, xy, e - m + 1 + s, m)
    shift_valid = _window(scenario, scenario.valid, e - m + 1 + s, m)
    fut_xy = _window(scenario, xy, e + 1, t)
    fut_valid = _window(scenario, scenario.valid, e + 1, t)
    sfut_xy = _window(scenario, xy, e + 1 + s, t)
    sfut_valid = _window(scenario, scenario.valid, e + 1 + s, t)

    # Agents observed in the history, nearest first by their last observed position.
    observed = hist_valid.any(axis=1)
    last = np.where(hist_valid, np.arange(m)[None, :], -1).max(axis=1)
    last_xy = hist_xy[np.arange(len(last)), np.maximum(last, 0)]
    dist = np.linalg.norm(last_xy, axis=1)
    keep = observed & (dist <= cfg.agent_radius_m)
    keep[f] = True
    order = [f] + [int(i) for i in np.argsort(dist, kind="stable") if keep[i] and i != f]
    order = order[: cfg.max_agents]

    a_cap, l_cap, p = cfg.max_agents, cfg.max_lanes, cfg.lane_points
    out: dict[str, np.ndarray] = {
        "agent_xy_m": np.zeros((a_cap, m, 2), np.float32),
        "agent_valid": np.zeros((a_cap, m), bool),
        "agent_type": np.zeros(a_cap, np.int64),
        "shift_agent_xy_m": np.zeros((a_cap, m, 2), np.float32),
        "shift_agent_valid": np.zeros((a_cap, m), bool),
        "lane_xy_m": np.zeros((l_cap, p, 2), np.float32),
        "lane_valid": np.zeros((l_cap, p), bool),
        "lane_is_intersection": np.zeros(l_cap, bool),
    }
    n = len(order)
    out["agent_valid"][:n] = hist_valid[order]
    out["agent_xy_m"][:n] = np.where(hist_valid[order][..., None], hist_xy[order], 0.0)
    out["shift_agent_valid"][:n] = shift_valid[order]
    out["shift_agent_xy_m"][:n] = np.where(shift_valid[order][..., None], shift_xy[order], 0.0)
    out["agent_type"][:n] = [OBJECT_TYPE_INDEX[scenario.object_types[i]] for i in order]

    pieces, inter = [], []
    frame = rotation_matrix(rotation)  # to_frame's matrix, made once for every lane
    for lane_index, line in enumerate(scenario.lanes.centerlines_m):
        cut = cut_polyline((line - origin) @ frame, cfg.lane_piece_m, p)
        pieces.append(cut)
        inter.extend([bool(scenario.lanes.is_intersection[lane_index])] * len(cut))
    if pieces:
        all_pieces = np.concatenate(pieces)
        piece_dist = np.linalg.norm(all_pieces, axis=-1).min(axis=1)
        near = np.flatnonzero(piece_dist <= cfg.lane_radius_m)
        near = near[np.argsort(piece_dist[near], kind="stable")][:l_cap]
        out["lane_xy_m"][: len(near)] = all_pieces[near]
        out["lane_valid"][: len(near)] = True
        out["lane_is_intersection"][: len(near)] = np.asarray(inter, bool)[near]

    out["future_xy_m"] = np.where(fut_valid[f][:, None], fut_xy[f], 0.0).astype(np.float32)
    out["future_valid"] = fut_valid[f]
    out["shift_future_xy_m"] = np.where(sfut_valid[f][:, None], sfut_xy[f], 0.0).astype(np.float32)
    out["shift_future_valid"] = sfut_valid[f]
    out["origin_xy_m"] = origin
    out["rotation_rad"] = np.asarray(rotation, np.float64)
    out["sample_rate_hz"] = np.asarray(scenario.sample_rate_hz, np.float32)
    return out
