"""Bring your own model: forecasts in (AV2 submissions, the plain layout), targets out.

The end-to-end test is the issue's done criterion: an AV2 submission made from the sample
scenario through the official column layout imports, clusters with a trained member of
another K, and yields target shards that pyarrow alone reads back in the world frame.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from teachers.cli.main import cli
from teachers.cluster.stage import ClusterConfig, cluster_chunk, cluster_targets
from teachers.data.formats.av2_submission import SUBMISSION_SCHEMA, Av2Submission
from teachers.data.formats.predictions import Predictions, stack_members
from teachers.data.formats.predictions_arrow import read_prediction_shard, write_prediction_shard
from teachers.data.formats.scenario import has_future
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    atomic_write_json,
    file_sha256,
    load_scenarios,
)
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import (
    load_targets,
    num_targets_of,
    read_targets_header,
    write_targets,
)
from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config
from teachers.data.sources.base import convert
from teachers.data.tools.export_targets import export_targets
from teachers.data.tools.import_predictions import (
    ImportFormat,
    import_predictions,
    reference_frame,
)
from teachers.data.view.features import FeatureConfig, scenario_features, to_source
from teachers.errors import (
    ColumnTypeError,
    HorizonMismatchError,
    InvalidValueError,
    MissingColumnError,
    NoFutureError,
    PredictionShardError,
    ProbabilitySumError,
    SchemaVersionError,
    UnknownScenarioError,
)

SID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
PROBS = (0.3, 0.25, 0.2, 0.1, 0.1, 0.05)
#: A tiny member for the sample's M = 50, T = 60, with K = 4 (the submission has K = 6).
MEMBER_SETS = [
    "model.hidden_dim=16", "model.num_heads=2", "model.grid_channels=8",
    "model.grid_extent_m=16.0", "model.voxel_size_m=4.0", "features.max_agents=4",
    "features.max_lanes=8", "optim.batch_size=8", "num_threads=1", "model.history_steps=50",
    "model.future_steps=60", "features.history_steps=50", "features.future_steps=60",
    "model.num_modes=4", "select_metric=min_fde_1",
]


def run(*args: str) -> Result:
    """``teachers ARGS`` in this process; fails the test on a non-zero exit."""
    result = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def write_sample_submission(scenario_parquet: Path, out: Path) -> Path:
    """An AV2 submission for the sample, built from its raw parquet in the official layout.

    Six modes: the focal track's true future shifted by fixed world-frame offsets, with the
    probabilities of :data:`PROBS`. Only pyarrow and the devkit's column names are used.
    """
    raw = pq.read_table(scenario_parquet).to_pydict()
    focal = raw["focal_track_id"][0]
    rows = sorted((t, x, y) for tid, t, x, y in zip(raw["track_id"], raw["timestep"],
                                                    raw["position_x"], raw["position_y"],
                                                    strict=True) if tid == focal and t >= 50)
    truth = np.array([(x, y) for _, x, y in rows])
    assert truth.shape == (60, 2)
    offsets = np.array([(0, 0), (3, 0), (0, 3), (-3, 0), (0, -3), (6, 6)], np.float64)
    modes = truth[None] + offsets[:, None]
    table = pa.table({
        "scenario_id": [SID] * 6, "track_id": [focal] * 6, "probability": list(PROBS),
        "predicted_trajectory_x": [m[:, 0].tolist() for m in modes],
        "predicted_trajectory_y": [m[:, 1].tolist() for m in modes]})
    pq.write_table(table, out)
    return out


@pytest.fixture(scope="module")
def sample(av2_sample_dir: Path, tmp_path_factory: pytest.TempPathFactory
           ) -> tuple[Path, Path]:
    """The sample's scenario shards and a submission file made from it."""
    root = tmp_path_factory.mktemp("byo")
    shards = root / "shards"
    convert(Argoverse2Adapter(Argoverse2Config(root=av2_sample_dir)), shards)
    parquet = av2_sample_dir / SID / f"scenario_{SID}.parquet"
    return shards, write_sample_submission(parquet, root / "submission.parquet")


@pytest.fixture(scope="module")
def trained(sample: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny member (K = 4) trained on the sample, one epoch: its ensemble directory."""
    shards, _ = sample
    ens = tmp_path_factory.mktemp("ens") / "ens"
    sets = [arg for item in MEMBER_SETS for arg in ("--set", item)]
    run("ensemble-train", *sets, "--train", str(shards), "--val", str(shards), "--epochs", "1",
        "--members", "1", "--backend", "serial", "--out", str(ens))
    return ens


def test_submission_imports_clusters_with_a_trained_member_and_exports(
        sample: tuple[Path, Path], trained: Path, tmp_path: Path) -> None:
    shards, submission = sample
    pred, targets, out = tmp_path / "pred", tmp_path / "targets", tmp_path / "targets.parquet"
    run("predict", "--ensemble", str(trained), "--shards", str(shards), "--backend", "serial",
        "--out", str(pred))
    run("predictions", "import", str(submission), "--shards", str(shards), "--out", str(pred),
        "--member-id", "submission")
    run("cluster", "--predictions", str(pred), "--J", "4", "--out", str(targets))
    run("targets", "export", str(targets), "--shards", str(shards), "--out", str(out))
    manifest = json.loads((targets / MANIFEST_NAME).read_text())
    assert manifest["member_modes"] == {"m00-seed0-lr1e-03": 4, "submission": 6}
    assert manifest["targets_version"] == 2 and manifest["sample_rate_hz"] == 10.0
    assert num_targets_of(targets) == 4
    # pyarrow alone (torch blocked): the exported targets, in the world frame.
    got = _without_torch(f"""
        import json, pyarrow.parquet as pq
        t = pq.read_table({str(out)!r})
        print(json.dumps({{"meta": {{k.decode(): v.decode()
                                    for k, v in t.schema.metadata.items()}},
                          "rows": t.to_pylist()}}))
    """)
    assert got["meta"]["teachers.num_targets"] == "4"
    assert got["meta"]["teachers.future_steps"] == "60"
    rows = got["rows"]
    assert [r["target_index"] for r in rows] == list(range(len(rows)))
    assert {r["scenario_id"] for r in rows} == {SID}
    assert abs(sum(r["probability"] for r in rows) - 1) < 1e-5
    # Half the weight is the submission's, which sits around the true future: the most
    # confident target is within metres of it in world coordinates (the tiny member's
    # modes are in the same frame, so nowhere near thousands of metres off).
    truth = pq.read_table(submission).to_pylist()[0]
    end = np.array([truth["predicted_trajectory_x"][-1], truth["predicted_trajectory_y"][-1]])
    ends = np.array([[r["predicted_trajectory_x"][-1], r["predicted_trajectory_y"][-1]]
                     for r in rows])
    assert np.linalg.norm(ends - end, axis=1).min() < 10.0
    assert all(r["track_id"] == truth["track_id"] for r in rows)


def test_evaluate_writes_a_submission_that_imports(sample: tuple[Path, Path], trained: Path,
                                                  tmp_path: Path) -> None:
    shards, _ = sample
    out = tmp_path / "eval-submission.parquet"
    (checkpoint,) = sorted(trained.glob("*/best.pt"))
    run("evaluate", "--checkpoint", str(checkpoint), "--shards", str(shards), "--max-shift",
        "0", "--out", str(tmp_path / "eval"), "--av2-submission", str(out))
    written = Av2Submission.from_parquet(out)
    (scenario,) = load_scenarios(shards)
    assert written.scenario_ids == [SID] and written.track_ids == [scenario.focal_track_id]
    assert written.pred_xy_m.shape == (1, 4, 60, 2)
    assert pq.read_table(out).schema.equals(SUBMISSION_SCHEMA)
    # Its bytes are the format object's: what the reader gives back, written again.
    written.to_parquet(tmp_path / "again.parquet")
    assert (tmp_path / "again.parquet").read_bytes() == out.read_bytes()
    summary = import_predictions(out, ImportFormat.AV2, shards, tmp_path / "pred", "eval")
    assert summary.num_modes == 4 and summary.num_scenarios == 1


def test_a_submission_alone_round_trips_to_the_world_frame(sample: tuple[Path, Path],
                                                           tmp_path: Path) -> None:
    shards, submission = sample
    pred, targets = tmp_path / "pred", tmp_path / "targets"
    summary = import_predictions(submission, ImportFormat.AV2, shards, pred, "sub")
    assert (summary.num_scenarios, summary.num_modes, summary.future_steps) == (1, 6, 60)
    again = import_predictions(submission, ImportFormat.AV2, shards, pred, "sub")
    assert not again.written
    cluster_targets(pred, targets, ClusterConfig(num_targets=6))
    export_targets(targets, tmp_path / "t.parquet")
    rows = pq.read_table(tmp_path / "t.parquet").to_pylist()
    sub = pq.read_table(submission).to_pylist()
    # Six distinct modes, J = 6: each target is one mode, by decreasing probability (the two
    # modes of 0.1 in either order), at its world position to float32 precision.
    assert [r["probability"] for r in rows] == pytest.approx(PROBS, abs=1e-6)
    modes = np.array([[s["predicted_trajectory_x"], s["predicted_trajectory_y"]] for s in sub])
    for r in rows:
        assert r["track_id"] is None
        xy = np.array([r["predicted_trajectory_x"], r["predicted_trajectory_y"]])
        mode = int(np.argmin(np.abs(modes - xy).max(axis=(1, 2))))
        np.testing.assert_allclose(xy, modes[mode], atol=2e-3)
        assert r["probability"] == pytest.approx(PROBS[mode], abs=1e-6)
    # The member's frames are the features' frames, so a trained member stacks with it.
    scenario = load_scenarios(shards)[0]
    feats = scenario_features(scenario, FeatureConfig(history_steps=50, future_steps=60))
    origin, rotation = reference_frame(scenario)
    np.testing.assert_array_equal(origin, feats["origin_xy_m"])
    assert rotation == float(feats["rotation_rad"])


def _plain_table(submission: Path, shards: Path, frame: str, with_mode: bool) -> pa.Table:
    sub = pq.read_table(submission).to_pylist()
    origin, rotation = reference_frame(load_scenarios(shards)[0])
    rows = []
    for mode, s in reversed(list(enumerate(sub))):  # any row order
        xy = np.stack([s["predicted_trajectory_x"], s["predicted_trajectory_y"]], axis=1)
        if frame == "focal":
            xy = (xy - origin) @ np.array([[np.cos(rotation), -np.sin(rotation)],
                                           [np.sin(rotation), np.cos(rotation)]])
        rows.append({"scenario_id": s["scenario_id"], **({"mode": mode} if with_mode else {}),
                     "probability": s["probability"], "trajectory_x": xy[:, 0].tolist(),
                     "trajectory_y": xy[:, 1].tolist(), "frame": frame})
    return pa.Table.from_pylist(rows)


@pytest.mark.parametrize("frame", ["world", "focal"])
def test_plain_layout_in_either_frame_equals_the_submission(sample: tuple[Path, Path],
                                                            tmp_path: Path, frame: str) -> None:
    shards, submission = sample
    path = tmp_path / "plain.parquet"
    pq.write_table(_plain_table(submission, shards, frame, with_mode=True), path)
    import_predictions(path, ImportFormat.PLAIN, shards, tmp_path / "p", "plain")
    import_predictions(submission, ImportFormat.AV2, shards, tmp_path / "p", "av2")
    plain = read_prediction_shard(tmp_path / "p/plain/shard-00000.parquet", 60)
    av2 = read_prediction_shard(tmp_path / "p/av2/shard-00000.parquet", 60)
    np.testing.assert_allclose(plain.pred_xy_m, av2.pred_xy_m, atol=1e-3)
    np.testing.assert_array_equal(plain.probs, av2.probs)
    np.testing.assert_array_equal(plain.origin_xy_m, av2.origin_xy_m)


def _edit(column: str, change: Callable[[list], list]) -> Callable[[pa.Table], pa.Table]:
    def apply(table: pa.Table) -> pa.Table:
        index = table.column_names.index(column)
        values = change(table.column(column).to_pylist())
        return table.set_column(index, column, pa.array(values, table.schema.field(column).type))
    return apply


BAD_SUBMISSIONS = [
    ("unknown-scenario", _edit("scenario_id", lambda v: ["nope"] * len(v)),
     UnknownScenarioError, "not in"),
    ("wrong-T", _edit("predicted_trajectory_x", lambda v: [x[:50] for x in v]),
     HorizonMismatchError, "expected T=60"),
    ("probs-not-1", _edit("probability", lambda v: [p * 0.5 for p in v]),
     ProbabilitySumError, "sum to 0.5"),
    ("nan", _edit("predicted_trajectory_y", lambda v: [[float("nan")] + y[1:] for y in v]),
     InvalidValueError, "NaN"),
    ("negative-prob", _edit("probability", lambda v: [-p for p in v]),
     InvalidValueError, "probability -"),
    ("not-focal", _edit("track_id", lambda v: ["138902"] * len(v)),
     InvalidValueError, "expected its focal track"),
    ("missing-column", lambda t: t.drop_columns(["probability"]), MissingColumnError,
     "probability"),
    ("string-probs", lambda t: t.set_column(2, "probability", pa.array(
        [str(p) for p in t.column(2).to_pylist()])), ColumnTypeError, "expected floating point"),
    ("a-mode-dropped", lambda t: t.slice(0, 5), ProbabilitySumError, "sum to 0.95"),
]


@pytest.mark.parametrize(("spoil", "error", "match"), [b[1:] for b in BAD_SUBMISSIONS],
                         ids=[b[0] for b in BAD_SUBMISSIONS])
def test_bad_submissions_raise_named_errors(sample: tuple[Path, Path], tmp_path: Path,
                                            spoil: Callable[[pa.Table], pa.Table],
                                            error: type[Exception], match: str) -> None:
    shards, submission = sample
    bad = tmp_path / "bad.parquet"
    pq.write_table(spoil(pq.read_table(submission)), bad)
    with pytest.raises(error, match=match):
        import_predictions(bad, ImportFormat.AV2, shards, tmp_path / "pred", "bad")
    assert not (tmp_path / "pred" / "bad" / MANIFEST_NAME).exists()


def test_plain_layout_refusals(sample: tuple[Path, Path], tmp_path: Path) -> None:
    shards, submission = sample
    table = _plain_table(submission, shards, "world", with_mode=True)
    cases = [
        (_edit("frame", lambda v: ["map"] * len(v))(table), InvalidValueError, "frame 'map'"),
        (_edit("mode", lambda v: [0] * len(v))(table), InvalidValueError, "mode"),
        (_edit("mode", lambda v: [9] * len(v))(table), InvalidValueError, "mode 9"),
    ]
    for bad, error, match in cases:
        pq.write_table(bad, tmp_path / "bad.parquet")
        with pytest.raises(error, match=match):
            import_predictions(tmp_path / "bad.parquet", ImportFormat.PLAIN, shards,
                               tmp_path / "pred", "bad")
    # Without a mode column the row order of a scenario is its mode order.
    pq.write_table(table.drop_columns(["mode"]), tmp_path / "ok.parquet")
    import_predictions(tmp_path / "ok.parquet", ImportFormat.PLAIN, shards, tmp_path / "p", "ok")
    got = read_prediction_shard(tmp_path / "p/ok/shard-00000.parquet", 60)
    assert got.probs[0].tolist() == pytest.approx(PROBS[::-1])


# ----------------------------------------------------------------------------- members of any K


def _member(name: str, k: int, seed: int, ids: list[str], t: int = 5) -> Predictions:
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(k), len(ids)).astype(np.float32)
    return Predictions(name, ids, rng.normal(0, 5, (len(ids), k, t, 2)).astype(np.float32),
                       probs, np.tile([10.0, -3.0], (len(ids), 1)), np.full(len(ids), 0.5))


def _write_set(root: Path, pred: Predictions) -> None:
    path = root / pred.member_id / "shard-00000.parquet"
    write_prediction_shard(path, pred)
    k = pred.pred_xy_m.shape[1]
    spec = ShardSetSpec("predictions", {"member_id": pred.member_id}, {}, 16)
    atomic_write_json(root / pred.member_id / MANIFEST_NAME, {
        **spec.header(), "num_modes": k, "shards": [
            {"name": path.name, "num_rows": len(pred.scenario_ids) * k,
             "sha256": file_sha256(path)}]})


def test_equal_K_targets_are_byte_identical_to_clustering_the_plain_stack(tmp_path: Path
                                                                           ) -> None:
    ids = [f"s{i}" for i in range(7)]
    preds = [_member(f"m{i}", 3, i, ids) for i in range(3)]
    for p in preds:
        _write_set(tmp_path / "pred", p)
    config = ClusterConfig(num_targets=4)
    cluster_targets(tmp_path / "pred", tmp_path / "t", config)
    # The stack as it always was: [S, N, K] reshaped to [S, N*K], weights = score / N.
    chunk = stack_members(preds)
    s, n, k, t, _ = chunk.pred_xy_m.shape
    xy, probs = chunk.pooled()
    assert xy.base is chunk.pred_xy_m or np.shares_memory(xy, chunk.pred_xy_m)
    result = cluster_chunk(chunk.pred_xy_m.reshape(s, n * k, t, 2),
                           chunk.probs.reshape(s, n * k).astype(np.float64) / n, config)
    expected = tmp_path / "expected.parquet"
    write_targets(expected, TeacherTargets(ids, result.centroids_xy_m, result.conf,
                                           result.mask, chunk.origin_xy_m, chunk.rotation_rad),
                  None, {"m0": 3, "m1": 3, "m2": 3})
    assert (tmp_path / "t" / "shard-00000.parquet").read_bytes() == expected.read_bytes()


def test_members_of_different_K_pool_their_real_modes(tmp_path: Path) -> None:
    ids = [f"s{i}" for i in range(5)]
    preds = [_member("a", 2, 0, ids), _member("b", 6, 1, ids)]
    chunk = stack_members(preds)
    assert chunk.pred_xy_m.shape == (5, 2, 6, 5, 2)
    assert chunk.member_modes == {"a": 2, "b": 6}
    xy, probs = chunk.pooled()
    np.testing.assert_array_equal(xy, np.concatenate([p.pred_xy_m for p in preds], axis=1))
    np.testing.assert_array_equal(probs, np.concatenate([p.probs for p in preds], axis=1))
    for p in preds:
        _write_set(tmp_path / "pred", p)
    summary = cluster_targets(tmp_path / "pred", tmp_path / "t", ClusterConfig(num_targets=3))
    assert summary.num_scenarios == 5
    header = read_targets_header(tmp_path / "t" / "shard-00000.parquet")
    assert header.member_modes == {"a": 2, "b": 6} and header.num_targets == 3


def test_members_in_other_frames_are_refused() -> None:
    ids = ["s0", "s1"]
    a, b = _member("a", 2, 0, ids), _member("b", 2, 1, ids)
    moved = Predictions("b", ids, b.pred_xy_m, b.probs, b.origin_xy_m + 1.0, b.rotation_rad)
    with pytest.raises(PredictionShardError, match="another focal frame"):
        stack_members([a, moved])


# ----------------------------------------------------------------------------- target shards


def _targets(with_frames: bool = True) -> TeacherTargets:
    xy = np.arange(2 * 3 * 4 * 2, dtype=np.float32).reshape(2, 3, 4, 2)
    conf = np.array([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]], np.float32)
    mask = conf > 0
    frames = (np.array([[100.0, 200.0], [-5.0, 7.0]]), np.array([0.3, -2.0]))
    return TeacherTargets(["a", "b"], np.where(mask[..., None, None], xy, 0), conf, mask,
                          *(frames if with_frames else (None, None)))


def test_target_shards_record_frames_J_and_rate(tmp_path: Path) -> None:
    targets = _targets()
    write_targets(tmp_path / "t.parquet", targets, 10.0, {"m": 6})
    header = read_targets_header(tmp_path / "t.parquet")
    assert (header.version, header.future_steps, header.num_targets, header.sample_rate_hz,
            header.member_modes) == (2, 4, 3, 10.0, {"m": 6})
    got = load_targets(tmp_path / "t.parquet", ["b", "a"], 4, 3)
    np.testing.assert_array_equal(got.teacher_xy_m, targets.teacher_xy_m[::-1])
    assert got.origin_xy_m is not None and targets.origin_xy_m is not None
    np.testing.assert_array_equal(got.origin_xy_m, targets.origin_xy_m[::-1])
    with pytest.raises(PredictionShardError, match="J=3"):
        load_targets(tmp_path / "t.parquet", ["a"], 4, 2)
    with pytest.raises(SchemaVersionError, match="Hz"):
        load_targets(tmp_path / "t.parquet", ["a"], 4, 3, sample_rate_hz=2.0)
    # Into another frame: the world positions stay where they are.
    assert targets.origin_xy_m is not None and targets.rotation_rad is not None
    frames = (targets.origin_xy_m + [[1.0, 2.0], [0.0, 0.0]], targets.rotation_rad + [0.1, 0])
    moved = load_targets(tmp_path / "t.parquet", ["a", "b"], 4, 3, frames=frames)
    world = to_source(targets.teacher_xy_m[0, :2].astype(np.float64), targets.origin_xy_m[0],
                      float(targets.rotation_rad[0]))
    np.testing.assert_allclose(to_source(moved.teacher_xy_m[0, :2].astype(np.float64),
                                         frames[0][0], float(frames[1][0])), world, atol=1e-4)
    np.testing.assert_array_equal(moved.teacher_xy_m[1], targets.teacher_xy_m[1])
    assert not moved.teacher_xy_m[0, 2].any()
    # Exported to the world frame.
    export_targets(tmp_path / "t.parquet", tmp_path / "w.parquet")
    row = pq.read_table(tmp_path / "w.parquet").to_pylist()[0]
    np.testing.assert_allclose(row["predicted_trajectory_x"], world[0, :, 0], atol=1e-9)


def test_version_1_target_shards_are_still_read(tmp_path: Path) -> None:
    targets = _targets(with_frames=False)
    table = pa.table({
        "scenario_id": ["a", "a", "b"], "target_index": pa.array([0, 1, 0], pa.int32()),
        "confidence": pa.array([0.5, 0.5, 1.0], pa.float32()),
        "trajectory_xy": pa.FixedSizeListArray.from_arrays(
            pa.array(targets.teacher_xy_m[targets.teacher_mask].reshape(-1), pa.float32()), 8),
    }).replace_schema_metadata({b"teachers.targets_version": b"1",
                                b"teachers.future_steps": b"4"})
    pq.write_table(table, tmp_path / "v1.parquet")
    got = load_targets(tmp_path / "v1.parquet", ["a", "b"], 4, 3)
    np.testing.assert_array_equal(got.teacher_xy_m, targets.teacher_xy_m)
    assert got.origin_xy_m is None and num_targets_of(tmp_path / "v1.parquet") == 2
    with pytest.raises(SchemaVersionError, match="no focal frames"):
        export_targets(tmp_path / "v1.parquet", tmp_path / "w.parquet")


def test_a_student_with_fewer_modes_than_J_is_refused_and_J_le_K_trains(
        sample: tuple[Path, Path], tmp_path: Path) -> None:
    shards, submission = sample
    import_predictions(submission, ImportFormat.AV2, shards, tmp_path / "pred", "sub")
    cluster_targets(tmp_path / "pred", tmp_path / "t", ClusterConfig(num_targets=6))
    sets = [arg for item in MEMBER_SETS for arg in ("--set", item)]
    result = CliRunner().invoke(cli, ["train", *sets, "--set", "loss.teacher=true", "--train",
                                      str(shards), "--val", str(shards), "--targets",
                                      str(tmp_path / "t"), "--epochs", "1", "--out",
                                      str(tmp_path / "student")])
    assert result.exit_code != 0
    assert "J=6" in str(result.exception) and "K=4" in str(result.exception)
    assert not (tmp_path / "student" / "best.pt").exists()
    # J = K: the student trains on the imported member's targets.
    cluster_targets(tmp_path / "pred", tmp_path / "t4", ClusterConfig(num_targets=4))
    run("train", *sets, "--set", "loss.teacher=true", "--train", str(shards), "--val",
        str(shards), "--targets", str(tmp_path / "t4"), "--epochs", "1", "--out",
        str(tmp_path / "student4"))
    assert (tmp_path / "student4" / "best.pt").exists()


# ----------------------------------------------------------------------------- without torch


def _without_torch(code: str) -> dict:
    """Run ``code`` in a fresh interpreter where importing torch fails; its JSON stdout."""
    prelude = "import sys\nsys.modules['torch'] = None\n"
    done = subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    return dict(json.loads(done.stdout))


def test_shards_are_read_without_torch(sample: tuple[Path, Path], tmp_path: Path) -> None:
    shards, submission = sample
    import_predictions(submission, ImportFormat.AV2, shards, tmp_path / "pred", "sub")
    write_targets(tmp_path / "t.parquet", _targets(), 10.0)
    got = _without_torch(f"""
        import json
        from pathlib import Path
        import teachers.data.formats.scenario, teachers.data.formats.shards
        import teachers.data.formats.av2_submission
        import teachers.data.tools.export_targets, teachers.data.tools.import_predictions
        import teachers.data.tools.export_submission
        from teachers.data.formats.predictions_arrow import read_prediction_shard
        from teachers.data.formats.shards import load_scenarios
        from teachers.data.formats.targets_arrow import load_targets
        sc = load_scenarios(Path({str(shards)!r}))
        pred = read_prediction_shard(Path({str(tmp_path / 'pred/sub/shard-00000.parquet')!r}),
                                     60)
        t = load_targets(Path({str(tmp_path / 't.parquet')!r}), ["a", "b"], 4, 3)
        print(json.dumps({{"scenarios": len(sc), "modes": pred.pred_xy_m.shape[1],
                          "targets": int(t.teacher_mask.sum()),
                          "torch": sys.modules.get("torch") is not None}}))
    """)
    assert got == {"scenarios": 1, "modes": 6, "targets": 3, "torch": False}


# ----------------------------------------------------------------------------- AV2 test split


@pytest.fixture(scope="module")
def test_split(av2_sample_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample cut to its 50 observed steps (as the test split ships), imported."""
    root = tmp_path_factory.mktemp("av2-test")
    src = av2_sample_dir / SID
    (root / "raw" / SID).mkdir(parents=True)
    table = pq.read_table(src / f"scenario_{SID}.parquet")
    keep = np.asarray(table.column("timestep").to_numpy()) < 50
    pq.write_table(table.filter(pa.array(keep)), root / "raw" / SID / f"scenario_{SID}.parquet")
    name = f"log_map_archive_{SID}.json"
    (root / "raw" / SID / name).write_bytes((src / name).read_bytes())
    convert(Argoverse2Adapter(Argoverse2Config(root=root / "raw")), root / "shards")
    return root / "shards"


def test_test_split_scenarios_import_without_a_future(test_split: Path) -> None:
    (scenario,) = load_scenarios(test_split)
    assert not has_future(scenario)
    assert scenario.source_ids["has_future"] is False
    assert scenario.num_steps == 110 and not scenario.valid[:, 50:].any()
    assert scenario.valid[scenario.focal_index, 49]
    with pytest.raises(NoFutureError, match="no future"):
        from teachers.evaluate import evaluate_checkpoints

        evaluate_checkpoints([], test_split, test_split.parent / "eval")


def test_test_split_predicts_and_exports_a_submission(test_split: Path, trained: Path,
                                                      sample: tuple[Path, Path],
                                                      tmp_path: Path) -> None:
    pred, out = tmp_path / "pred", tmp_path / "submission.parquet"
    run("predict", "--ensemble", str(trained), "--shards", str(test_split), "--backend",
        "serial", "--out", str(pred))
    (member,) = sorted(pred.iterdir())
    run("predictions", "export", str(member), "--shards", str(test_split), "--av2-submission",
        str(out))
    table = pq.read_table(out)
    assert table.column_names == ["scenario_id", "track_id", "probability",
                                  "predicted_trajectory_x", "predicted_trajectory_y"]
    assert table.num_rows == 4 and set(table.column("scenario_id").to_pylist()) == {SID}
    # And back in: the round trip gives the member's own predictions.
    import_predictions(out, ImportFormat.AV2, test_split, tmp_path / "again", "back")
    first = read_prediction_shard(member / "shard-00000.parquet", 60)
    back = read_prediction_shard(tmp_path / "again/back/shard-00000.parquet", 60)
    np.testing.assert_allclose(back.pred_xy_m, first.pred_xy_m, atol=1e-3)
    np.testing.assert_allclose(back.probs, first.probs, atol=1e-7)


def test_calibrated_evaluate_writes_tempered_probabilities(sample: tuple[Path, Path],
                                                           tmp_path: Path) -> None:
    from teachers.data.view.dataset import build_feature_store
    from teachers.metrics.temperature import temper_probs
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint

    shards, _ = sample
    sets = [arg for item in MEMBER_SETS if item != "model.num_modes=4"
            for arg in ("--set", item)]
    run("train", *sets, "--set", "model.num_modes=6", "--train", str(shards), "--val",
        str(shards), "--epochs", "1", "--out", str(tmp_path / "run"))
    checkpoint = tmp_path / "run/best.pt"
    out = tmp_path / "sub.parquet"
    run("evaluate", "--checkpoint", str(checkpoint), "--shards", str(shards), "--max-shift",
        "0", "--calibrate-on", str(shards), "--out", str(tmp_path / "eval"),
        "--av2-submission", str(out))
    temperature = json.loads((tmp_path / "eval/metrics.json").read_text()
                             )["rows"]["run"]["score_temperature"]
    model, cfg = model_from_checkpoint(checkpoint, "cpu")
    scenarios = load_scenarios(shards)
    _, probs = predict_store(model, build_feature_store(scenarios, cfg.features))
    # fitted on its one scenario the temperature is not 1 (the test would prove nothing
    # otherwise), so tempered and raw probabilities differ
    assert temperature != 1.0
    written = Av2Submission.from_parquet(out)
    np.testing.assert_allclose(written.probs, temper_probs(probs, temperature), atol=1e-6)
    assert not np.allclose(written.probs, probs, atol=1e-3)
