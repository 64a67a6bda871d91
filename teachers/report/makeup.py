"""What a split holds: sites, speeds, turns and junctions of its windows.

A choice made on val carries to test only when the two hold the same kind of traffic; the
make-up puts numbers on that. Per window: its *site* (a CommonRoad file's site, an Argoverse
city, else the dataset), the focal agent's speed at the last history step (from its last
position difference, so every source is measured alike), whether it *turns* (heading change
over the future above :data:`TURN_THRESHOLD_RAD`), and whether it is an *intersection*
window (its last observed position or its future within
:data:`~teachers.metrics.subsets.DEFAULT_INTERSECTION_RADIUS_M` of a junction lane, the flag the
ablation's tables use).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.metrics.subsets import near_intersection

#: A window turns when the focal heading changes by more than this over the future (30 deg).
TURN_THRESHOLD_RAD = math.radians(30.0)


def scenario_site(scenario: Scenario) -> str:
    """Where a window was recorded: CommonRoad site, Argoverse city, else the dataset name."""
    ids = scenario.source_ids
    if "group" in ids:
        return str(ids["group"]).rsplit("-", 1)[0]
    if ids.get("city"):
        return str(ids["city"])
    return scenario.dataset


@dataclass(frozen=True)
class SplitMakeup:
    """The make-up of one set of windows.

    Attributes:
        windows: Windows counted.
        site_shares: Site -> share of the windows, largest first.
        median_focal_speed_mps: Median focal speed at the last history step, m/s.
        slow_share: Share of windows whose focal speed is under 2 m/s.
        turning_share: Share of windows whose focal heading changes by more than 30 deg
            over the future (of those with a recorded heading at both ends).
        intersection_share: Share of intersection windows.
    """

    windows: int
    site_shares: dict[str, float]
    median_focal_speed_mps: float
    slow_share: float
    turning_share: float
    intersection_share: float

    def to_json(self) -> dict[str, object]:
        """A JSON-able form (for manifests and reports)."""
        return {"windows": self.windows, "site_shares": dict(self.site_shares),
                "median_focal_speed_mps": self.median_focal_speed_mps,
                "slow_share": self.slow_share, "turning_share": self.turning_share,
                "intersection_share": self.intersection_share}


def heading_change_rad(heading_start_rad: np.ndarray, heading_end_rad: np.ndarray) -> np.ndarray:
    """``[S]`` absolute heading change, wrapped to [0, pi]."""
    change = np.asarray(heading_end_rad, np.float64) - np.asarray(heading_start_rad, np.float64)
    return np.abs(np.angle(np.exp(1j * change)))


@dataclass(frozen=True)
class WindowCovariates:
    """What the make-up counts, per window (``S`` windows, in order).

    Attributes:
        sites: ``S`` sites (:func:`scenario_site`).
        speed_mps: ``[S]`` focal speed at the last history step, m/s (0 without two steps).
        turning: ``[S]`` bool, heading change over the future above 30 deg.
        junction: ``[S]`` bool, an intersection window.
    """

    sites: tuple[str, ...]
    speed_mps: np.ndarray
    turning: np.ndarray
    junction: np.ndarray


def window_covariates(scenarios: Sequence[Scenario]) -> WindowCovariates:
    """Site, focal speed, turning and junction flags of every window (module docstring)."""
    count = len(scenarios)
    speed = np.zeros(count)
    turning = np.zeros(count, bool)
    for i, sc in enumerate(scenarios):
        f, e = sc.focal_index, sc.history_steps - 1
        end = sc.history_steps + sc.future_steps - 1
        if e >= 1 and sc.valid[f, e] and sc.valid[f, e - 1]:
            speed[i] = float(np.linalg.norm(sc.xy_m[f, e] - sc.xy_m[f, e - 1])) * \
                sc.sample_rate_hz
        if sc.valid[f, e] and sc.valid[f, end]:
            turning[i] = heading_change_rad(sc.heading_rad[f, e], sc.heading_rad[f, end]) > \
                TURN_THRESHOLD_RAD
    if count == 0:
        return WindowCovariates((), speed, turning, np.zeros(0, bool))
    arrays = build_feature_store(scenarios, FeatureConfig(
        history_steps=scenarios[0].history_steps, future_steps=scenarios[0].future_steps)).arrays
    path = np.concatenate([arrays["agent_xy_m"][:, 0, -1:], arrays["future_xy_m"]], axis=1)
    path_valid = np.concatenate([arrays["agent_valid"][:, 0, -1:], arrays["future_valid"]],
                                axis=1)
    junction = near_intersection(arrays["lane_xy_m"], arrays["lane_valid"],
                                 arrays["lane_is_intersection"], path, path_valid)
    return WindowCovariates(tuple(scenario_site(sc) for sc in scenarios), speed, turning,
                            np.asarray(junction, bool))


def split_makeup(scenarios: Sequence[Scenario]) -> SplitMakeup:
    """The make-up of a set of windows (see the module docstring).

    Args:
        scenarios: The windows.

    Returns:
        Their make-up; shares are NaN for an empty set.
    """
    return makeup_of(window_covariates(scenarios))


def makeup_of(cov: WindowCovariates) -> SplitMakeup:
    """The make-up of windows from their covariates (:func:`window_covariates`)."""
    count = len(cov.sites)
    if count == 0:
        return SplitMakeup(0, {}, math.nan, math.nan, math.nan, math.nan)
    sites: dict[str, int] = {}
    for site in cov.sites:
        sites[site] = sites.get(site, 0) + 1
    shares = {s: n / count for s, n in sorted(sites.items(), key=lambda kv: (-kv[1], kv[0]))}
    return SplitMakeup(count, shares, float(np.median(cov.speed_mps)),
                       float(np.mean(cov.speed_mps < 2.0)), float(cov.turning.mean()),
                       float(cov.junction.mean()))


def format_makeup(makeup: SplitMakeup, label: str) -> str:
    """One line: ``label: N windows, sites a 67% / b 33%, median focal speed ..., ...``."""
    if makeup.windows == 0:
        return f"{label}: no windows"
    sites = " / ".join(f"{s} {100 * v:.0f}%" for s, v in makeup.site_shares.items())
    return (f"{label}: {makeup.windows} windows; sites {sites}; median focal speed "
            f"{makeup.median_focal_speed_mps:.1f} m/s ({100 * makeup.slow_share:.0f}% under "
            f"2 m/s); turning {100 * makeup.turning_share:.0f}%; intersection "
            f"{100 * makeup.intersection_share:.0f}%")
