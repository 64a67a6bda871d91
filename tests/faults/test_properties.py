"""Property tests: readers, k-means laws and shard round trips on generated data.

What tests/cluster/test_kmeans.py already checks (permutation invariance of points, confidences
summing to 1, centroids inside the hull, seeded determinism) is not repeated; added here: J
larger than the number of distinct trajectories, invariance to how scenarios are batched (the
cluster stage's chunk size), and invariance to the scale of the weights. Readers: generated AV2
tracks and CommonRoad obstacles through the real adapters. Round trips: scenario shard sets of
any shard size, prediction shards and teacher-target shards.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teachers.cluster.kmeans import weighted_kmeans
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import read_prediction_shard, write_prediction_shard
from teachers.data.formats.shards import ShardSetSpec, iter_scenarios, read_manifest
from teachers.data.formats.shards import write_scenario_shards as write_shards
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import load_targets, write_targets
from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config
from teachers.data.sources.base import convert
from teachers.data.sources.commonroad.adapter import CommonRoadConfig, file_windows
from teachers.data.sources.commonroad.reader import read_commonroad_file
from teachers.data.sources.synthetic import straight_road_scenario
from tests.data import test_argoverse2 as av2
from tests.data.test_commonroad import _document, _lanelet, _obstacle

SETTINGS = settings(max_examples=15, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _tmp() -> Path:
    # hypothesis reruns a test body many times; each example gets its own directory.
    return Path(tempfile.mkdtemp(prefix="teachers-prop-"))


# ----------------------------------------------------------------------------- k-means laws


@SETTINGS
@given(distinct=st.integers(1, 3), copies=st.integers(1, 4), extra_j=st.integers(1, 4),
       seed=st.integers(0, 2**16))
def test_kmeans_more_targets_than_distinct_trajectories(distinct: int, copies: int,
                                                        extra_j: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 10, (distinct, 5, 2)).astype(np.float32)
    base[:, 0] = np.arange(distinct)[:, None] * 20.0  # make them surely distinct
    traj = np.repeat(base, copies, axis=0)[None]
    weights = rng.uniform(0.1, 1.0, (1, distinct * copies))
    j = distinct + extra_j
    res = weighted_kmeans(traj, weights, j, seed=1)
    assert res.mask[0].sum() == distinct and not res.mask[0, distinct:].any()
    np.testing.assert_allclose(res.conf[0].sum(), 1.0, rtol=1e-6)
    # Each target is one of the distinct trajectories, carrying exactly its weight share.
    share = weights[0].reshape(distinct, copies).sum(axis=1) / weights.sum()
    for slot in range(distinct):
        match = np.flatnonzero(np.abs(base - res.centroids_xy_m[0, slot]).max(axis=(1, 2))
                               < 1e-4)
        assert len(match) == 1
        assert res.conf[0, slot] == pytest.approx(share[match[0]], abs=1e-5)


@settings(max_examples=30, deadline=None)
@given(scenarios=st.integers(2, 6), points=st.integers(3, 10), j=st.integers(1, 4),
       split=st.integers(1, 5), seed=st.integers(0, 2**16))
def test_kmeans_does_not_depend_on_batching(scenarios: int, points: int, j: int, split: int,
                                            seed: int) -> None:
    rng = np.random.default_rng(seed)
    traj = rng.normal(0, 15, (scenarios, points, 4, 2)).astype(np.float32)
    weights = rng.uniform(0, 1, (scenarios, points))
    whole = weighted_kmeans(traj, weights, j, seed=5)
    cut = min(split, scenarios - 1)
    parts = [weighted_kmeans(traj[s], weights[s], j, seed=5)
             for s in (slice(0, cut), slice(cut, None))]
    for name in ("centroids_xy_m", "conf", "mask", "labels"):
        np.testing.assert_array_equal(
            getattr(whole, name), np.concatenate([getattr(p, name) for p in parts]), name)


@SETTINGS
@given(scenarios=st.integers(2, 6), points=st.integers(3, 10), j=st.integers(1, 4),
       other=st.integers(0, 5), seed=st.integers(0, 2**16))
def test_kmeans_scenario_ignores_other_scenarios_content(scenarios: int, points: int, j: int,
                                                         other: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    traj = rng.normal(0, 15, (scenarios, points, 4, 2)).astype(np.float32)
    weights = rng.uniform(0, 1, (scenarios, points))
    first = weighted_kmeans(traj, weights, j, seed=5)
    k = other % scenarios
    traj[k] = rng.normal(0, 15, traj[k].shape)
    weights[k] = rng.uniform(0, 1, points)
    again = weighted_kmeans(traj, weights, j, seed=5)
    keep = np.arange(scenarios) != k
    for name in ("centroids_xy_m", "conf", "mask", "labels"):
        np.testing.assert_array_equal(getattr(first, name)[keep], getattr(again, name)[keep])


@SETTINGS
@given(points=st.integers(2, 10), j=st.integers(1, 4), scale=st.sampled_from([0.25, 2.0, 8.0]),
       seed=st.integers(0, 2**16))
def test_kmeans_confidences_do_not_depend_on_weight_scale(points: int, j: int, scale: float,
                                                          seed: int) -> None:
    rng = np.random.default_rng(seed)
    traj = rng.normal(0, 15, (1, points, 4, 2)).astype(np.float32)
    weights = rng.uniform(0.05, 1, (1, points))
    a = weighted_kmeans(traj, weights, j, seed=2)
    b = weighted_kmeans(traj, weights * scale, j, seed=2)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(a.conf, b.conf, atol=1e-5)
    np.testing.assert_allclose(a.centroids_xy_m, b.centroids_xy_m, atol=1e-3)


# ----------------------------------------------------------------------------- AV2 reader


def _av2_table(rng: np.random.Generator, sample: pa.Table, agents: int) -> tuple[pa.Table,
                                                                               dict[str, Any]]:
    """Generated tracks in the AV2 layout around the sample's focal position; focal is 'F'."""
    focal_xy = np.array(av2.focal_last_xy(sample))
    rows: dict[str, list[Any]] = {name: [] for name in sample.column_names}
    truth: dict[str, Any] = {}
    for a in range(agents):
        track = "F" if a == 0 else f"t{a}"
        start, stop = (0, 110) if a == 0 else sorted(rng.integers(0, 111, 2).tolist())
        stop = max(stop, start + 1)
        steps = np.arange(start, stop)
        xy = focal_xy + rng.normal(0, 5, 2) + np.cumsum(rng.normal(0, 0.3, (len(steps), 2)),
                                                        axis=0)
        truth[track] = (steps, xy)
        n = len(steps)
        values = {"observed": (steps < 50).tolist(), "track_id": [track] * n,
                  "object_type": ["vehicle"] * n, "object_category": [3 if a == 0 else 2] * n,
                  "timestep": steps.tolist(), "position_x": xy[:, 0].tolist(),
                  "position_y": xy[:, 1].tolist(), "heading": rng.uniform(-3, 3, n).tolist(),
                  "velocity_x": rng.normal(0, 3, n).tolist(),
                  "velocity_y": rng.normal(0, 3, n).tolist()}
        for name in sample.column_names:
            rows[name] += values[name] if name in values else [sample[name][0].as_py()] * n
    rows["focal_track_id"] = ["F"] * len(rows["track_id"])
    return pa.table(rows, schema=sample.schema), truth


@SETTINGS
@given(agents=st.integers(1, 5), seed=st.integers(0, 2**16))
def test_av2_reader_round_trips_generated_tracks(av2_sample_dir: Path, agents: int,
                                                 seed: int) -> None:
    folder = av2_sample_dir / av2.SID
    sample = pq.read_table(folder / f"scenario_{av2.SID}.parquet")
    map_obj = json.loads((folder / f"log_map_archive_{av2.SID}.json").read_text())
    table, truth = _av2_table(np.random.default_rng(seed), sample, agents)
    root = _tmp()
    av2.write_scenario(root / "in", table, map_obj)
    convert(Argoverse2Adapter(Argoverse2Config(root=root / "in")), root / "out")
    [sc] = list(iter_scenarios(root / "out"))
    assert sc.focal_track_id == "F" and sc.scenario_id == av2.SID
    by_id = {tid: i for i, tid in enumerate(sc.track_ids)}
    for track, (steps, xy) in truth.items():
        if track not in by_id:  # the adapter may drop tracks it cannot use; never the focal
            assert track != "F"
            continue
        i = by_id[track]
        assert np.flatnonzero(sc.valid[i]).tolist() == steps.tolist()
        np.testing.assert_array_equal(sc.xy_m[i, steps], xy)


# ----------------------------------------------------------------------------- CommonRoad reader


@SETTINGS
@given(steps=st.integers(55, 90), speed=st.floats(2.0, 20.0), y=st.floats(0.5, 3.0),
       others=st.integers(0, 2))
def test_commonroad_reader_round_trips_generated_obstacles(steps: int, speed: float, y: float,
                                                           others: int) -> None:
    speed, y = round(speed, 2), round(y, 2)
    lanes = _lanelet(1, 0.0, x1=400.0)
    body = lanes + _obstacle(10, list(range(steps)), "2018b", y=y, speed=speed)
    body += "".join(_obstacle(20 + o, list(range(steps)), "2018b", y=y + 3.5 * (o + 1) % 3.5,
                              speed=speed + o + 1) for o in range(others))
    path = _tmp() / "ZAM_Prop-1_1_T-1.xml"
    path.write_text(_document(body))
    config = CommonRoadConfig()
    windows = file_windows(read_commonroad_file(path), config)
    window = config.history_steps + config.future_steps + config.extra_steps
    starts = list(range(0, steps - window + 1, config.stride_steps))
    focal_10 = [sc for sc in windows if sc.focal_track_id == "10"]
    assert len(focal_10) == len(starts)
    assert len(windows) == len(starts) * (1 + others)
    for sc, start in zip(focal_10, starts, strict=True):
        i = sc.focal_index
        along = (start + np.arange(window)) * speed * 0.1
        np.testing.assert_allclose(sc.xy_m[i, :, 0], np.round(along, 4), atol=1e-9)
        np.testing.assert_allclose(sc.xy_m[i, :, 1], y, atol=1e-9)
        assert sc.valid[i].all()


# ----------------------------------------------------------------------------- shard round trips


@SETTINGS
@given(count=st.integers(1, 9), shard_size=st.integers(1, 4), seed=st.integers(0, 999))
def test_scenario_shard_set_round_trip_any_shard_size(count: int, shard_size: int,
                                                      seed: int) -> None:
    rng = np.random.default_rng(seed)
    scenarios = [straight_road_scenario(f"p{seed}/{i}", num_agents=int(rng.integers(1, 4)),
                                        heading_rad=float(rng.uniform(-3, 3)), seed=seed + i)
                 for i in range(count)]
    out = _tmp() / "set"
    manifest = write_shards(scenarios, out, ShardSetSpec("scenarios", {"s": seed}, {},
                                                         shard_size))
    assert manifest == read_manifest(out)
    assert [s["num_rows"] for s in manifest["shards"]] == \
        [min(shard_size, count - i) for i in range(0, count, shard_size)]
    back = list(iter_scenarios(out))
    assert [sc.scenario_id for sc in back] == [sc.scenario_id for sc in scenarios]
    for got, want in zip(back, scenarios, strict=True):
        for name in ("xy_m", "valid", "heading_rad", "velocity_mps"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert got.track_ids == want.track_ids and got.source_ids == want.source_ids


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return (e / e.sum(axis=-1, keepdims=True)).astype(np.float32)


@SETTINGS
@given(s=st.integers(1, 6), k=st.integers(1, 6), t=st.integers(1, 8), seed=st.integers(0, 999))
def test_prediction_shard_round_trip(s: int, k: int, t: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pred = Predictions(
        "m00", [f"sc{i}" for i in range(s)],
        rng.normal(0, 30, (s, k, t, 2)).astype(np.float32),
        _softmax(rng.normal(0, 2, (s, k))),
        rng.normal(0, 1000, (s, 2)), rng.uniform(-np.pi, np.pi, s))
    path = _tmp() / "shard-00000.parquet"
    write_prediction_shard(path, pred)
    back = read_prediction_shard(path, t)
    # (An empty shard is refused by design: tests/ensemble/test_predict.py, case "empty".)
    assert back.scenario_ids == pred.scenario_ids
    assert back.member_id == "m00"
    np.testing.assert_array_equal(back.pred_xy_m.reshape(s, -1), pred.pred_xy_m.reshape(s, -1))
    np.testing.assert_array_equal(back.probs.reshape(s, -1), pred.probs.reshape(s, -1))
    np.testing.assert_array_equal(back.origin_xy_m.reshape(s, 2), pred.origin_xy_m)
    np.testing.assert_array_equal(back.rotation_rad, pred.rotation_rad)


@SETTINGS
@given(n=st.integers(1, 6), j=st.integers(1, 6), t=st.integers(1, 8), seed=st.integers(0, 999))
def test_target_shard_round_trip(n: int, j: int, t: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, j + 1, n)
    mask = np.arange(j)[None, :] < counts[:, None]
    conf = np.where(mask, rng.uniform(0.1, 1.0, (n, j)), 0.0)
    conf = (conf / conf.sum(axis=1, keepdims=True)).astype(np.float32)
    xy = np.where(mask[..., None, None], rng.normal(0, 20, (n, j, t, 2)), 0).astype(np.float32)
    ids = [f"sc{i}" for i in range(n)]
    path = _tmp() / "shard-00000.parquet"
    write_targets(path, TeacherTargets(ids, xy, conf, mask))
    order = list(rng.permutation(n))  # the trainer's order need not be the file's
    got = load_targets(path, [ids[i] for i in order], t, j)
    got_xy, got_conf, got_mask = got.teacher_xy_m, got.teacher_conf, got.teacher_mask
    np.testing.assert_array_equal(got_mask, mask[order])
    np.testing.assert_array_equal(got_conf, conf[order])
    np.testing.assert_array_equal(got_xy, xy[order])
