"""Inputs of the simple forecaster, built from scenario shards with numpy and pyarrow only.

The frame is the one every ``teachers`` model predicts in and every target shard stores
(``teachers.data.view.features``): origin at the focal agent's position at the last history step
``e = history_steps - 1``, x axis along its heading at ``e``. Per scenario::

    hist_xy_m      [M, 2]  float32   focal history, metres (0 where not observed)
    hist_vel_mps   [M, 2]  float32   focal velocity, m/s, rotated into the frame
    hist_valid     [M]     bool
    lane_xy_m      [P, 2]  float32   the P lane-centerline points nearest to the origin
    lane_dir       [P, 2]  float32   unit travel direction of the lane at each point
    lane_valid     [P]     bool      (fewer than P points near: the rest is padding)
    future_xy_m    [T, 2]  float32   focal ground truth
    future_valid   [T]     bool
    origin_xy_m    [2]     float64   the frame in the source (world) frame
    rotation_rad   []      float64

Nothing here imports torch: the arrays go to any framework.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.data.formats.shards import MANIFEST_NAME, iter_scenarios
from teachers.data.formats.targets_arrow import load_targets, num_targets_of

ARRAY_FIELDS = ("hist_xy_m", "hist_vel_mps", "hist_valid", "lane_xy_m", "lane_dir",
                "lane_valid", "future_xy_m", "future_valid", "origin_xy_m", "rotation_rad")


@dataclass(frozen=True)
class InputConfig:
    """How a scenario becomes the forecaster's input.

    Attributes:
        history_steps: M, observed steps fed to the model.
        future_steps: T, steps to predict.
        lane_points: P, lane-centerline points kept, nearest to the origin first.
        lane_spacing_m: Centerlines are resampled to points this far apart before the pick.
        lane_radius_m: Points farther than this from the origin are dropped.
    """

    history_steps: int = 20
    future_steps: int = 30
    lane_points: int = 48
    lane_spacing_m: float = 4.0
    lane_radius_m: float = 60.0


@dataclass
class ForecastInputs:
    """The inputs of ``S`` scenarios, one array per field (shapes in the module docstring).

    Attributes:
        scenario_ids: ``S`` ids, in shard order.
        hist_xy_m: ``[S, M, 2]``.
        hist_vel_mps: ``[S, M, 2]``.
        hist_valid: ``[S, M]``.
        lane_xy_m: ``[S, P, 2]``.
        lane_dir: ``[S, P, 2]``.
        lane_valid: ``[S, P]``.
        future_xy_m: ``[S, T, 2]``.
        future_valid: ``[S, T]``.
        origin_xy_m: ``[S, 2]``.
        rotation_rad: ``[S]``.
    """

    scenario_ids: list[str]
    hist_xy_m: np.ndarray
    hist_vel_mps: np.ndarray
    hist_valid: np.ndarray
    lane_xy_m: np.ndarray
    lane_dir: np.ndarray
    lane_valid: np.ndarray
    future_xy_m: np.ndarray
    future_valid: np.ndarray
    origin_xy_m: np.ndarray
    rotation_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.scenario_ids)


def focal_frame(scenario: Scenario) -> tuple[np.ndarray, float]:
    """``(origin [2], rotation)`` of the focal frame: position and heading at step ``M - 1``."""
    e, f = scenario.history_steps - 1, scenario.focal_index
    return scenario.xy_m[f, e].astype(np.float64), float(scenario.heading_rad[f, e])


def _into_frame(xy: np.ndarray, origin: np.ndarray, rotation: float) -> np.ndarray:
    """World points ``[..., 2]`` into the frame (``R(rotation)^T (xy - origin)``)."""
    c, s = np.cos(rotation), np.sin(rotation)
    return (xy - origin) @ np.array([[c, -s], [s, c]])


def _lane_points(scenario: Scenario, origin: np.ndarray, rotation: float,
                 cfg: InputConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(points [N, 2], directions [N, 2])`` of every centerline, resampled, in the frame."""
    points, dirs = [], []
    for line in scenario.lanes.centerlines_m:
        local = _into_frame(line, origin, rotation)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(local, axis=0), axis=1))])
        if arc[-1] <= 0:
            continue
        at = np.linspace(0.0, arc[-1], max(2, int(np.ceil(arc[-1] / cfg.lane_spacing_m)) + 1))
        xy = np.stack([np.interp(at, arc, local[:, 0]), np.interp(at, arc, local[:, 1])], -1)
        step = np.gradient(xy, axis=0)
        points.append(xy)
        dirs.append(step / np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-6))
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(points), np.concatenate(dirs)


def scenario_inputs(scenario: Scenario, cfg: InputConfig) -> dict[str, np.ndarray]:
    """The arrays of one scenario (see the module docstring)."""
    m, t, p = cfg.history_steps, cfg.future_steps, cfg.lane_points
    if m > scenario.history_steps or t > scenario.future_steps:
        raise ValueError(f"{scenario.source_file}: scenario {scenario.scenario_id} has "
                         f"M={scenario.history_steps}, T={scenario.future_steps}; the inputs "
                         f"need M={m}, T={t}")
    e, f = scenario.history_steps - 1, scenario.focal_index
    origin, rotation = focal_frame(scenario)
    c, s = np.cos(rotation), np.sin(rotation)
    hist = slice(e - m + 1, e + 1)
    fut = slice(e + 1, e + 1 + t)
    hist_valid = scenario.valid[f, hist]
    fut_valid = scenario.valid[f, fut]
    hist_xy = np.where(hist_valid[:, None], _into_frame(scenario.xy_m[f, hist], origin, rotation),
                       0.0)
    vel = scenario.velocity_mps[f, hist].astype(np.float64) @ np.array([[c, -s], [s, c]])
    fut_xy = np.where(fut_valid[:, None], _into_frame(scenario.xy_m[f, fut], origin, rotation),
                      0.0)
    lane_xy, lane_dir = np.zeros((p, 2)), np.zeros((p, 2))
    lane_valid = np.zeros(p, bool)
    points, dirs = _lane_points(scenario, origin, rotation, cfg)
    dist = np.linalg.norm(points, axis=1)
    near = np.flatnonzero(dist <= cfg.lane_radius_m)
    near = near[np.argsort(dist[near], kind="stable")][:p]
    lane_xy[:len(near)], lane_dir[:len(near)], lane_valid[:len(near)] = \
        points[near], dirs[near], True
    return {
        "hist_xy_m": hist_xy.astype(np.float32),
        "hist_vel_mps": np.where(hist_valid[:, None], vel, 0.0).astype(np.float32),
        "hist_valid": hist_valid.copy(),
        "lane_xy_m": lane_xy.astype(np.float32),
        "lane_dir": lane_dir.astype(np.float32),
        "lane_valid": lane_valid,
        "future_xy_m": fut_xy.astype(np.float32),
        "future_valid": fut_valid.copy(),
        "origin_xy_m": origin,
        "rotation_rad": np.asarray(rotation, np.float64),
    }


def build_inputs(scenarios: list[Scenario], cfg: InputConfig) -> ForecastInputs:
    """Stack :func:`scenario_inputs` of every scenario, in order."""
    rows = [scenario_inputs(sc, cfg) for sc in scenarios]
    if not rows:
        raise ValueError("no scenarios to build inputs from")
    stacked = {name: np.stack([r[name] for r in rows]) for name in ARRAY_FIELDS}
    return ForecastInputs([sc.scenario_id for sc in scenarios], **stacked)


def load_inputs(shards: Path, cfg: InputConfig, cache_dir: Path | None = None,
                limit: int = 0) -> ForecastInputs:
    """Inputs of a scenario shard set, cached per (set manifest, config) when ``cache_dir``.

    Args:
        shards: A scenario shard set directory (or one shard file).
        cfg: The input config.
        cache_dir: Where to keep an ``.npz`` keyed by the set's manifest and ``cfg``; None:
            no cache.
        limit: Only the first ``limit`` scenarios (0: all).
    """
    cache = None
    if cache_dir is not None and (shards / MANIFEST_NAME).is_file():
        key = hashlib.sha256((shards / MANIFEST_NAME).read_bytes() + json.dumps(
            [asdict(cfg), limit], sort_keys=True).encode()).hexdigest()[:16]
        cache = cache_dir / f"{shards.name}-{key}.npz"
        if cache.is_file():
            with np.load(cache, allow_pickle=False) as z:
                return ForecastInputs([str(v) for v in z["scenario_ids"]],
                                      **{n: z[n] for n in ARRAY_FIELDS})
    scenarios: list[Scenario] = []
    for sc in iter_scenarios(shards):
        if limit and len(scenarios) >= limit:
            break
        scenarios.append(sc)
    inputs = build_inputs(scenarios, cfg)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp.npz")
        np.savez(tmp, scenario_ids=np.asarray(inputs.scenario_ids),
                 **{f.name: getattr(inputs, f.name) for f in fields(inputs)
                    if f.name != "scenario_ids"})
        tmp.replace(cache)
    return inputs


def load_teacher_arrays(targets: Path, inputs: ForecastInputs,
                        sample_rate_hz: float = 10.0) -> dict[str, np.ndarray]:
    """The teacher targets of ``inputs``' scenarios, in the same order and frame.

    ``frames=`` hands ``load_targets`` this example's focal frames: targets recorded in
    another frame (version 2 shards) are moved into them; version 1 shards carry no frame and
    are, by construction, in the focal frame of :func:`focal_frame`.

    Returns:
        ``teacher_xy_m [S, J, T, 2]``, ``teacher_conf [S, J]``, ``teacher_mask [S, J]``.
    """
    loaded = load_targets(targets, inputs.scenario_ids, inputs.future_xy_m.shape[1],
                          num_targets_of(targets),
                          frames=(inputs.origin_xy_m, inputs.rotation_rad),
                          sample_rate_hz=sample_rate_hz)
    return {"teacher_xy_m": loaded.teacher_xy_m, "teacher_conf": loaded.teacher_conf,
            "teacher_mask": loaded.teacher_mask}
