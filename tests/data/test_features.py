import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.bench_features import cut_polyline_as_written_first
from teachers.data.geometry import resample_polyline
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import augment_batch, build_feature_store, collate_indices
from teachers.data.view.features import (
    FeatureConfig,
    cut_polyline,
    scenario_features,
    to_frame,
    to_source,
)
from teachers.errors import ConfigError, InvalidValueError, TrackTooShortError


@pytest.mark.parametrize(
    ("heading", "point", "expected"),
    [
        (0.0, (101.0, -50.0), (1.0, 0.0)),
        (np.pi / 2, (100.0, -49.0), (1.0, 0.0)),
        (np.pi / 2, (99.0, -50.0), (0.0, 1.0)),
        (np.pi, (99.0, -50.0), (1.0, 0.0)),
    ],
    ids=["east", "north-ahead", "north-left", "west-ahead"],
)
def test_to_frame_hand_cases(heading: float, point: tuple, expected: tuple) -> None:
    out = to_frame(np.array(point), np.array([100.0, -50.0]), heading)
    np.testing.assert_allclose(out, expected, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(-3.2, 3.2), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_frame_round_trip(heading: float, x: float, y: float) -> None:
    pts = np.array([[x, y], [x + 1, y - 2]])
    origin = np.array([3.0, -7.0])
    np.testing.assert_allclose(to_source(to_frame(pts, origin, heading), origin, heading), pts,
                               atol=1e-6)


def test_resample_and_cut_polylines() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    np.testing.assert_allclose(resample_polyline(line, 3), [[0, 0], [10, 0], [10, 10]])
    pieces = cut_polyline(line, piece_m=5.0, num_points=2)
    assert pieces.shape == (4, 2, 2)
    np.testing.assert_allclose(pieces[1], [[5, 0], [10, 0]])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)), min_size=2, max_size=40),
       st.floats(0.5, 50.0), st.integers(2, 20))
def test_cut_polyline_keeps_its_first_bytes(points: list, piece_m: float,
                                            num_points: int) -> None:
    """Lane features (and every model trained on them) keep their bytes across its rewrite."""
    line = np.asarray(points, np.float64)
    got = cut_polyline(line, piece_m, num_points)
    want = cut_polyline_as_written_first(line, piece_m, num_points)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()


def test_focal_frame_and_windows() -> None:
    sc = straight_road_scenario(heading_rad=np.pi / 2, speed_mps=10.0)
    feats = scenario_features(sc, FeatureConfig(shift_steps=2))
    np.testing.assert_allclose(feats["agent_xy_m"][0, -1], [0, 0], atol=0.1)
    # Driving along +x of the focal frame at ~1 m per step.
    np.testing.assert_allclose(feats["future_xy_m"][-1], [30.0, 0.0], atol=0.2)
    np.testing.assert_allclose(feats["shift_agent_xy_m"][0, -1], [2.0, 0.0], atol=0.2)
    np.testing.assert_allclose(feats["shift_agent_xy_m"][0, :-2], feats["agent_xy_m"][0, 2:])
    assert feats["shift_future_valid"].sum() == 30  # 55 steps hold the shifted future
    assert feats["lane_valid"].any(axis=1).sum() > 0
    assert feats["agent_valid"][:3].all() and not feats["agent_valid"][3:].any()


def test_shifted_future_beyond_track_is_masked() -> None:
    sc = straight_road_scenario(num_steps=50)
    feats = scenario_features(sc, FeatureConfig(shift_steps=3))
    assert feats["shift_future_valid"].sum() == 27
    assert not feats["shift_future_valid"][-3:].any()


def test_config_and_length_errors() -> None:
    with pytest.raises(ConfigError, match="shift_steps"):
        FeatureConfig(shift_steps=-1)
    with pytest.raises(ConfigError, match="unknown"):
        FeatureConfig.from_dict({"history": 3})
    with pytest.raises(TrackTooShortError, match="synthetic/0"):
        scenario_features(straight_road_scenario(), FeatureConfig(future_steps=60))


def test_collate_trims_and_augment_flips() -> None:
    scs = [straight_road_scenario(f"s{i}", num_agents=1 + i, seed=i) for i in range(3)]
    store = build_feature_store(scs, FeatureConfig(max_agents=8))
    batch = collate_indices(store, np.array([0, 1]))
    assert batch["agent_xy_m"].shape[:2] == (2, 2)
    gen = torch.Generator().manual_seed(0)
    aug = augment_batch(batch, gen, flip_prob=1.0, scale_range=(2.0, 2.0))
    torch.testing.assert_close(aug["future_xy_m"][..., 0], 2 * batch["future_xy_m"][..., 0])
    torch.testing.assert_close(aug["future_xy_m"][..., 1], -2 * batch["future_xy_m"][..., 1])
    torch.testing.assert_close(aug["agent_valid"], batch["agent_valid"])


def test_augment_moves_teacher_targets_with_the_scene() -> None:
    scs = [straight_road_scenario("s0")]
    batch = collate_indices(build_feature_store(scs, FeatureConfig()), np.array([0]))
    batch["teacher_xy_m"] = batch["future_xy_m"][:, None].repeat(1, 3, 1, 1)
    aug = augment_batch(batch, torch.Generator().manual_seed(0), flip_prob=1.0,
                        scale_range=(1.5, 1.5))
    torch.testing.assert_close(aug["teacher_xy_m"][:, 0], aug["future_xy_m"])


@pytest.mark.parametrize("rate_hz", [10.0, 5.0, 2.5])
def test_sample_rate_reaches_the_batch(rate_hz: float) -> None:
    # velocity inputs read dt = 1 / sample_rate_hz of each batch item
    scs = [dataclasses.replace(straight_road_scenario(f"s{i}", seed=i), sample_rate_hz=rate_hz)
           for i in range(2)]
    batch = collate_indices(build_feature_store(scs, FeatureConfig()), np.array([1, 0]))
    assert batch["sample_rate_hz"].dtype == torch.float32
    assert batch["sample_rate_hz"].tolist() == [rate_hz, rate_hz]


@pytest.mark.parametrize("rate_hz", [0.0, -10.0, float("nan"), float("inf")])
def test_scenario_without_a_usable_sample_rate_is_refused(rate_hz: float) -> None:
    # By the type itself (every reader builds a Scenario), and by the features of a scenario
    # changed after it was built.
    with pytest.raises(InvalidValueError, match="synthetic/0.*sample_rate_hz"):
        dataclasses.replace(straight_road_scenario(), sample_rate_hz=rate_hz)
    sc = straight_road_scenario()
    object.__setattr__(sc, "sample_rate_hz", rate_hz)
    with pytest.raises(InvalidValueError, match="synthetic/0.*sample_rate_hz"):
        scenario_features(sc, FeatureConfig())
