"""The cluster stage end to end: shards in, targets out, resume, refusals, CLI, Dask."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.cluster import stage
from teachers.cluster.aggregate import endpoint_nms
from teachers.cluster.config import NmsFill
from teachers.cluster.kmeans import weighted_kmeans
from teachers.cluster.stage import ClusterConfig, Method, cluster_targets, read_cluster_inputs
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import write_prediction_shard
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    PARTIAL_NAME,
    ShardSetSpec,
    atomic_write_json,
    file_sha256,
    read_manifest,
)
from teachers.data.formats.targets_arrow import load_targets
from teachers.errors import (
    ConfigError,
    EmptyInputError,
    InputFormatError,
    PredictionShardError,
    SchemaVersionError,
    StaleShardsError,
)
from teachers.parallel import Backend, ParallelConfig

STEPS, MODES, PER_SHARD, SHARDS = 8, 3, 12, 2
MEMBERS = ("m0", "m1", "m2")
CONFIG = ClusterConfig(num_targets=4, chunk_size=5)


def _ids(shard: int) -> list[str]:
    return [f"sc{shard}-{i:02d}" for i in range(PER_SHARD)]


def _member_predictions(member: int, shard: int, steps: int = STEPS) -> Predictions:
    rng = np.random.default_rng(100 * member + shard)
    t = np.arange(1, steps + 1, dtype=np.float32)[None, None, :] / steps
    end = rng.normal(0, 10, (PER_SHARD, MODES, 2)).astype(np.float32)
    # Members agree on the modes up to noise, so the clusters are shared ones.
    common = np.random.default_rng(shard).normal(0, 10, (PER_SHARD, MODES, 2))
    end = (common + 0.3 * end / 10).astype(np.float32)
    xy = end[:, :, None, :] * t[..., None]
    logits = rng.normal(0, 1, (PER_SHARD, MODES))
    probs = (np.exp(logits) / np.exp(logits).sum(1, keepdims=True)).astype(np.float32)
    return Predictions(f"m{member}", _ids(shard), xy.astype(np.float32), probs,
                             np.zeros((PER_SHARD, 2)), np.zeros(PER_SHARD))


def _write_member(pred_dir: Path, member: str, preds: dict[int, Predictions]) -> None:
    out = pred_dir / member
    shards = []
    for shard, pred in sorted(preds.items()):
        path = out / f"shard-{shard:05d}.parquet"
        write_prediction_shard(path, pred)
        shards.append({"name": path.name, "num_scenarios": len(pred.scenario_ids),
                       "num_rows": len(pred.scenario_ids) * MODES, "sha256": file_sha256(path)})
    spec = ShardSetSpec("predictions", {"member_id": member}, {"checkpoint": member}, PER_SHARD)
    atomic_write_json(out / MANIFEST_NAME, {**spec.header(), "shards": shards})


@pytest.fixture()
def pred_dir(tmp_path: Path) -> Path:
    root = tmp_path / "pred"
    for m, member in enumerate(MEMBERS):
        _write_member(root, member, {s: _member_predictions(m, s) for s in range(SHARDS)})
    return root


def _bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("shard-*.parquet"))}


def test_end_to_end_targets(pred_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "targets"
    summary = cluster_targets(pred_dir, out, CONFIG)
    assert (summary.num_shards, summary.num_written) == (SHARDS, SHARDS)
    assert summary.num_scenarios == SHARDS * PER_SHARD and summary.members == MEMBERS
    manifest = read_manifest(out)
    assert manifest is not None and manifest["kind"] == "targets"
    assert manifest["config"]["num_targets"] == 4 and manifest["config"]["method"] == "kmeans"
    assert manifest["inputs"] == {m: file_sha256(pred_dir / m / MANIFEST_NAME) for m in MEMBERS}
    assert [s["sha256"] for s in manifest["shards"]] == [
        file_sha256(out / f"shard-{i:05d}.parquet") for i in range(SHARDS)]
    ids = _ids(0) + _ids(1)
    got = load_targets(out, ids, STEPS, 4)
    xy, conf = got.teacher_xy_m, got.teacher_conf
    np.testing.assert_allclose(conf.sum(axis=1), 1, atol=1e-5)
    # Same numbers as clustering the stacked members directly (weights = score / members).
    preds = [_member_predictions(m, 0) for m in range(len(MEMBERS))]
    traj = np.stack([p.pred_xy_m for p in preds], 1).reshape(PER_SHARD, -1, STEPS, 2)
    weights = np.stack([p.probs for p in preds], 1).reshape(PER_SHARD, -1).astype(
        np.float64) / len(MEMBERS)
    direct = [weighted_kmeans(traj[i:i + 5], weights[i:i + 5], 4) for i in range(0, 12, 5)]
    np.testing.assert_array_equal(xy[:PER_SHARD], np.concatenate(
        [np.where(d.mask[..., None, None], d.centroids_xy_m, 0) for d in direct]))
    np.testing.assert_allclose(conf[:PER_SHARD], np.concatenate([d.conf for d in direct]),
                               atol=1e-7)


def test_read_cluster_inputs_is_what_the_stage_clusters(pred_dir: Path) -> None:
    shards = list(read_cluster_inputs(pred_dir))
    assert [ids for ids, _, _ in shards] == [_ids(0), _ids(1)]
    preds = [_member_predictions(m, 1) for m in range(len(MEMBERS))]
    _, traj, weights = shards[1]
    np.testing.assert_array_equal(
        traj, np.stack([p.pred_xy_m for p in preds], 1).reshape(PER_SHARD, -1, STEPS, 2))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)
    assert weights.shape == (PER_SHARD, len(MEMBERS) * MODES)


def test_nms_method(pred_dir: Path, tmp_path: Path) -> None:
    config = ClusterConfig(num_targets=3, method=Method.NMS, nms_threshold_m=1.5)
    cluster_targets(pred_dir, tmp_path / "t", config)
    got = load_targets(tmp_path / "t", _ids(0), STEPS, 3)
    conf, mask = got.teacher_conf, got.teacher_mask
    np.testing.assert_allclose(conf.sum(axis=1), 1, atol=1e-5)
    assert mask.all()  # filled: 9 candidates of distinct endpoints per scenario
    manifest = read_manifest(tmp_path / "t")
    assert manifest is not None
    assert {k: manifest["config"][k] for k in ("method", "nms_threshold_m", "nms_fill")} == {
        "method": "nms", "nms_threshold_m": 1.5, "nms_fill": "heaviest"}
    # Same numbers as NMS of the stacked members directly.
    _, traj, weights = next(iter(read_cluster_inputs(pred_dir)))
    direct = endpoint_nms(traj, weights, 3, threshold_m=1.5)
    np.testing.assert_array_equal(got.teacher_xy_m, direct.centroids_xy_m)
    # Resumes to the same bytes; another threshold or fill is another set.
    expected = _bytes(tmp_path / "t")
    (tmp_path / "t" / "shard-00000.parquet").unlink()
    assert cluster_targets(pred_dir, tmp_path / "t", config).num_written == 1
    assert _bytes(tmp_path / "t") == expected
    for other in (dataclasses.replace(config, nms_threshold_m=2.0),
                  dataclasses.replace(config, nms_fill=NmsFill.NONE)):
        with pytest.raises(StaleShardsError, match="config"):
            cluster_targets(pred_dir, tmp_path / "t", other)


def test_kmeans_key_has_no_nms_fill() -> None:
    """k-means reads no ``nms_fill``: sets made before it existed keep their key."""
    assert "nms_fill" not in ClusterConfig().to_dict()
    assert ClusterConfig(method=Method.NMS).to_dict()["nms_fill"] == "heaviest"


def test_cli_nms(pred_dir: Path, tmp_path: Path) -> None:
    base = ["cluster", "--predictions", str(pred_dir), "--J", "3", "--method", "nms"]
    result = CliRunner().invoke(cli, [*base, "--nms-threshold-m", "1.5", "--nms-fill", "none",
                                      "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    manifest = read_manifest(tmp_path / "a")
    assert manifest is not None
    assert (manifest["config"]["nms_threshold_m"], manifest["config"]["nms_fill"]) == (
        1.5, "none")
    # The older spelling of the option still works.
    old = CliRunner().invoke(cli, [*base, "--nms-threshold", "1.5", "--nms-fill", "none",
                                   "--out", str(tmp_path / "b")])
    assert old.exit_code == 0, old.output
    assert _bytes(tmp_path / "a") == _bytes(tmp_path / "b")


def test_resume_gives_the_bytes_of_an_uninterrupted_run(pred_dir: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    whole = tmp_path / "whole"
    cluster_targets(pred_dir, whole, CONFIG)
    expected = _bytes(whole)
    # A deleted shard of a finished set is rebuilt, the other kept.
    (whole / "shard-00001.parquet").unlink()
    assert cluster_targets(pred_dir, whole, CONFIG).num_written == 1
    assert _bytes(whole) == expected
    # A run killed after its first shard resumes from the partial manifest.
    broken = tmp_path / "broken"
    real = stage._cluster_shard

    def die_on_second(job: stage._ShardJob) -> dict:
        if job.name.endswith("00001.parquet"):
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(stage, "_cluster_shard", die_on_second)
    with pytest.raises(KeyboardInterrupt):
        cluster_targets(pred_dir, broken, CONFIG)
    assert (broken / PARTIAL_NAME).exists() and not (broken / MANIFEST_NAME).exists()
    monkeypatch.setattr(stage, "_cluster_shard", real)
    assert cluster_targets(pred_dir, broken, CONFIG).num_written == 1
    assert _bytes(broken) == expected
    assert not (broken / PARTIAL_NAME).exists()
    assert read_manifest(broken) == read_manifest(whole)


def test_stale_and_foreign_sets_are_refused(pred_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "t"
    cluster_targets(pred_dir, out, CONFIG)
    other = ClusterConfig(num_targets=2, chunk_size=5)
    with pytest.raises(StaleShardsError, match="config"):
        cluster_targets(pred_dir, out, other)
    assert cluster_targets(pred_dir, out, other, overwrite=True).num_written == SHARDS
    # Changed inputs: a member's manifest differs.
    _write_member(pred_dir, "m0", {s: _member_predictions(9, s) for s in range(SHARDS)})
    with pytest.raises(StaleShardsError, match="inputs"):
        cluster_targets(pred_dir, out, other)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "shard-00000.parquet").write_bytes(b"not ours")
    with pytest.raises(StaleShardsError, match="without a manifest"):
        cluster_targets(pred_dir, foreign, CONFIG)


def test_missing_member_shard(pred_dir: Path, tmp_path: Path) -> None:
    _write_member(pred_dir, "m2", {0: _member_predictions(2, 0)})  # no shard 1
    with pytest.raises(PredictionShardError, match=r"\['m2'\] have no shard-00001"):
        cluster_targets(pred_dir, tmp_path / "t", CONFIG)
    loose = ClusterConfig(num_targets=4, chunk_size=5, allow_missing_members=True)
    summary = cluster_targets(pred_dir, tmp_path / "t", loose)
    assert summary.num_scenarios == SHARDS * PER_SHARD
    conf = load_targets(tmp_path / "t", _ids(1), STEPS, 4).teacher_conf
    np.testing.assert_allclose(conf.sum(axis=1), 1, atol=1e-5)


def test_missing_scenarios_and_unfinished_members(pred_dir: Path, tmp_path: Path) -> None:
    part = _member_predictions(1, 0)
    keep = slice(0, PER_SHARD - 2)
    short = Predictions("m1", part.scenario_ids[keep], part.pred_xy_m[keep],
                              part.probs[keep], part.origin_xy_m[keep], part.rotation_rad[keep])
    _write_member(pred_dir, "m1", {0: short, 1: _member_predictions(1, 1)})
    with pytest.raises(PredictionShardError, match="no prediction for scenario"):
        cluster_targets(pred_dir, tmp_path / "a", CONFIG)
    loose = ClusterConfig(num_targets=4, chunk_size=5, allow_missing_members=True)
    cluster_targets(pred_dir, tmp_path / "a", loose)
    conf = load_targets(tmp_path / "a", _ids(0), STEPS, 4).teacher_conf
    np.testing.assert_allclose(conf.sum(axis=1), 1, atol=1e-5)
    (pred_dir / "m2" / MANIFEST_NAME).unlink()
    with pytest.raises(InputFormatError, match="not a finished shard set"):
        cluster_targets(pred_dir, tmp_path / "b", CONFIG)
    assert cluster_targets(pred_dir, tmp_path / "b", loose).members == ("m0", "m1")


@pytest.mark.parametrize("kwargs", [{"num_targets": 0}, {"restarts": 0}, {"chunk_size": 0},
                                    {"tol": -1.0}, {"nms_threshold_m": -2.0},
                                    {"method": "kmeans"}, {"nms_fill": "none"}],
                         ids=["J", "restarts", "chunk", "tol", "nms-threshold", "method-str",
                              "nms-fill-str"])
def test_config_validates(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        ClusterConfig(**kwargs)


def test_empty_predictions_directory(tmp_path: Path) -> None:
    (tmp_path / "pred").mkdir()
    with pytest.raises(EmptyInputError):
        cluster_targets(tmp_path / "pred", tmp_path / "t", CONFIG)


def _nan(pred: Predictions) -> Predictions:
    pred.pred_xy_m[3, 1, 2, 0] = np.nan
    return pred


def _unnormalised(pred: Predictions) -> Predictions:
    pred.probs[2] *= 0.5
    return pred


def _negative(pred: Predictions) -> Predictions:
    pred.probs[1, 0] = -0.1
    return pred


def _duplicate(pred: Predictions) -> Predictions:
    # Spoiled after construction (which validates): the reader sees a split scenario.
    pred.scenario_ids[5] = pred.scenario_ids[3]  # not adjacent
    return pred


BAD_SHARDS = [
    pytest.param(_nan, PredictionShardError, "NaN", id="nan-trajectory"),
    pytest.param(_unnormalised, PredictionShardError, "sum to", id="scores-not-summing"),
    pytest.param(_negative, PredictionShardError, "negative", id="negative-score"),
    pytest.param(_duplicate, PredictionShardError, "duplicated", id="duplicate-rows"),
]


@pytest.mark.parametrize("spoil, error, match", BAD_SHARDS)
def test_bad_prediction_shards_raise(pred_dir: Path, tmp_path: Path, spoil, error, match) -> None:
    _write_member(pred_dir, "m1", {0: spoil(_member_predictions(1, 0)),
                                   1: _member_predictions(1, 1)})
    with pytest.raises(error, match=match):
        cluster_targets(pred_dir, tmp_path / "t", CONFIG)


def test_schema_drift_between_members(pred_dir: Path, tmp_path: Path) -> None:
    _write_member(pred_dir, "m1", {s: _member_predictions(1, s, steps=STEPS + 2)
                                   for s in range(SHARDS)})
    with pytest.raises(SchemaVersionError, match="steps"):
        cluster_targets(pred_dir, tmp_path / "t", CONFIG)


CLI_ERRORS = [
    pytest.param(["--J", "0"], "--J", id="J-zero"),
    pytest.param(["--method", "mean"], "--method", id="unknown-method"),
    pytest.param(["--nms-threshold-m", "-1"], "--nms-threshold-m", id="negative-nms-radius"),
    pytest.param(["--nms-fill", "mean"], "--nms-fill", id="unknown-nms-fill"),
    pytest.param(["--jobs", "0"], "--jobs", id="jobs-zero"),
    pytest.param(["--scheduler", "tcp://h:1"], "needs --backend dask", id="scheduler-no-dask"),
    pytest.param(["--backend", "dask", "--scheduler", "h:1"], "scheduler", id="bad-address"),
]


def test_cli_runs_and_reports(pred_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "t"
    args = ["cluster", "--predictions", str(pred_dir), "--out", str(out), "--J", "4",
            "--chunk-size", "5"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert f"{SHARDS} target shards ({SHARDS} written now)" in result.output
    again = CliRunner().invoke(cli, args)
    assert "(0 written now)" in again.output
    stale = CliRunner().invoke(cli, [*args[:-3], "3"])
    assert stale.exit_code != 0 and isinstance(stale.exception, StaleShardsError)


@pytest.mark.parametrize("extra, message", CLI_ERRORS)
def test_cli_rejects_bad_options(pred_dir: Path, tmp_path: Path, extra: list[str],
                                 message: str) -> None:
    result = CliRunner().invoke(cli, ["cluster", "--predictions", str(pred_dir), "--out",
                                      str(tmp_path / "t"), *extra])
    assert result.exit_code == 2 and message in result.output
    assert not (tmp_path / "t").exists()


def _dask_command() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("dask")
    if found is None:
        pytest.skip("no dask command-line tool")
    return [found]


def test_real_dask_cluster_matches_serial(pred_dir: Path, tmp_path: Path) -> None:
    """A scheduler and two workers on loopback, started and torn down by this test."""
    distributed = pytest.importorskip("distributed")
    dask = _dask_command()
    scheduler_file = tmp_path / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--scheduler-file", str(scheduler_file), "--no-dashboard"],
                              **quiet)]
    try:
        deadline = time.monotonic() + 30
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert scheduler_file.exists(), "the Dask scheduler did not start"
        for _ in range(2):
            procs.append(subprocess.Popen(
                [*dask, "worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1",
                 "--host", "127.0.0.1", "--no-nanny", "--no-dashboard"], **quiet))
        with distributed.Client(scheduler_file=str(scheduler_file), timeout=30) as client:
            client.wait_for_workers(2, timeout=30)
            address = client.scheduler.address
        summary = cluster_targets(pred_dir, tmp_path / "dask", CONFIG,
                                  ParallelConfig(Backend.DASK, scheduler=address))
        assert summary.num_written == SHARDS
    finally:
        if scheduler_file.exists():
            try:
                with distributed.Client(scheduler_file=str(scheduler_file), timeout=10) as c:
                    c.shutdown()
            except OSError:
                pass  # already gone: the processes are stopped below either way
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    cluster_targets(pred_dir, tmp_path / "serial", CONFIG)
    assert _bytes(tmp_path / "dask") == _bytes(tmp_path / "serial")
    assert read_manifest(tmp_path / "dask") == read_manifest(tmp_path / "serial")


def test_uniform_weighting_hand_worked() -> None:
    """Two members, K = 3 and K = 2 (padded), one scenario missing the second member."""
    from teachers.cluster.config import Weighting
    from teachers.data.formats.predictions import EnsembleChunk

    s, n, k = 2, 2, 3
    probs = np.array([[[0.7, 0.2, 0.1], [0.9, 0.1, 0.0]],
                      [[0.5, 0.3, 0.2], [0.0, 0.0, 0.0]]], np.float32)
    present = np.array([[True, True], [True, False]])
    mode_present = np.array([[True, True, True], [True, True, False]])
    chunk = EnsembleChunk(["a", "b"], ["m0", "m1"], np.zeros((s, n, k, 4, 2), np.float32),
                          probs, present, np.zeros((s, 2)), np.zeros(s), mode_present)
    _, scores = stage._pooled(chunk, Weighting.SCORES)
    np.testing.assert_allclose(scores, [[0.35, 0.1, 0.05, 0.45, 0.05],
                                        [0.5, 0.3, 0.2, 0.0, 0.0]], atol=1e-7)
    _, uniform = stage._pooled(chunk, Weighting.UNIFORM)
    # each member present shares 1 / members present equally over its own modes
    np.testing.assert_allclose(uniform, [[1 / 6, 1 / 6, 1 / 6, 1 / 4, 1 / 4],
                                         [1 / 3, 1 / 3, 1 / 3, 0.0, 0.0]], atol=1e-12)


def test_uniform_weighting_end_to_end(pred_dir: Path, tmp_path: Path) -> None:
    """The CLI option reaches the clustering; the default keeps the set's old key."""
    from teachers.cluster.config import Weighting

    out = tmp_path / "t"
    result = CliRunner().invoke(cli, ["cluster", "--predictions", str(pred_dir), "--out",
                                      str(out), "--J", "4", "--weighting", "uniform"])
    assert result.exit_code == 0, result.output
    manifest = read_manifest(out)
    assert manifest is not None and manifest["config"]["weighting"] == "uniform"
    assert "weighting" not in ClusterConfig().to_dict()
    _, traj, _ = next(iter(read_cluster_inputs(pred_dir)))
    direct = weighted_kmeans(traj[:5], np.full(traj[:5].shape[:2], 1 / traj.shape[1]), 4)
    got = load_targets(out, _ids(0)[:5], STEPS, 4)
    np.testing.assert_allclose(got.teacher_conf, direct.conf, atol=1e-6)
    assert ClusterConfig(weighting=Weighting.UNIFORM).to_dict()["weighting"] == "uniform"
