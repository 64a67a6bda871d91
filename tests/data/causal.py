"""One check for every reader: what a window observes never depends on its future."""

from __future__ import annotations

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.data.view.features import FeatureConfig, scenario_features

#: The arrays a model reads of a window (its reference window; the shifted window of the
#: temporal consistency is a later window by design and is left out with ``shift_steps=0``).
MODEL_INPUTS = ("agent_xy_m", "agent_valid", "agent_type", "lane_xy_m", "lane_valid",
                "lane_is_intersection", "origin_xy_m", "rotation_rad")


def assert_future_does_not_leak(a: Scenario, b: Scenario, cfg: FeatureConfig | None = None
                                ) -> None:
    """``a`` and ``b`` differ in their future only: their observed steps and model inputs
    must be byte-identical (and their futures must differ, or the check proves nothing)."""
    m = a.history_steps
    assert b.history_steps == m
    assert not np.array_equal(a.xy_m[:, m:], b.xy_m[:, m:]), "the futures do not differ"
    for name in ("xy_m", "heading_rad", "velocity_mps", "valid"):
        assert getattr(a, name)[:, :m].tobytes() == getattr(b, name)[:, :m].tobytes(), name
    cfg = cfg or FeatureConfig(history_steps=min(m, 20), future_steps=min(a.future_steps, 30),
                               shift_steps=0)
    fa, fb = scenario_features(a, cfg), scenario_features(b, cfg)
    for key in MODEL_INPUTS:
        assert fa[key].tobytes() == fb[key].tobytes(), key
