import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.predictions import Predictions, stack_members
from teachers.data.formats.predictions_arrow import (
    predictions_to_table,
    read_prediction_shard,
    write_prediction_shard,
)
from teachers.data.formats.shards import MANIFEST_NAME, PARTIAL_NAME, file_sha256, iter_scenarios
from teachers.data.view.dataset import build_feature_store
from teachers.ensemble import predict as predict_module
from teachers.ensemble.members import grid_members, load_base_values, train_ensemble
from teachers.ensemble.predict import predict_ensemble
from teachers.errors import (
    CheckpointError,
    ConfigError,
    PredictionShardError,
    SchemaError,
    SchemaVersionError,
    StaleShardsError,
)
from teachers.models import devices
from teachers.models.inference import predict_store
from teachers.parallel import Backend, ParallelConfig
from teachers.train.checkpoint import model_from_checkpoint
from tests.train.conftest import TINY, write_synthetic

SERIAL = ParallelConfig(Backend.SERIAL)
MEMBERS = ["m00-seed0-lr1e-03", "m03-seed1-lr5e-04"]
SHARDS = ["shard-00000.parquet", "shard-00001.parquet", "shard-00002.parquet"]
T = 30


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two tiny finished members and a scenario set of three shards (16 + 16 + 4)."""
    root = tmp_path_factory.mktemp("pred")
    train_dir = write_synthetic(root / "train", 16, 0)
    scenarios = write_synthetic(root / "scenarios", 36, 2)
    base = load_base_values(None, [*TINY, "optim.epochs=1", f"data.train={train_dir}"])
    members = grid_members(base, [0, 1], [1e-3, 5e-4])
    train_ensemble([members[0], members[3]], root / "ENS", SERIAL)
    return root / "ENS", scenarios


@pytest.fixture(scope="module")
def predicted(ensemble: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    ens, scenarios = ensemble
    out = tmp_path_factory.mktemp("out") / "PRED"
    summaries = predict_ensemble(ens, scenarios, out, batch_size=8, parallel=SERIAL)
    assert [(s.member_id, s.shards_written, s.num_scenarios) for s in summaries] == \
        [(m, 3, 36) for m in MEMBERS]
    return out


def _record_calls(monkeypatch: pytest.MonkeyPatch, name: str,
                  record: Callable[..., object]) -> list[object]:
    """Wrap ``teachers.ensemble.predict.NAME``: each call appends ``record(*args)`` first."""
    calls: list[object] = []
    real = getattr(predict_module, name)

    def recording(*args: object, **kwargs: object) -> object:
        calls.append(record(*args))
        return real(*args, **kwargs)

    monkeypatch.setattr(predict_module, name, recording)
    return calls


def _bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_prediction_shards_align_with_scenario_shards(ensemble: tuple[Path, Path],
                                                      predicted: Path) -> None:
    ens, scenarios = ensemble
    scenario_manifest = json.loads((scenarios / MANIFEST_NAME).read_text())
    for mid in MEMBERS:
        manifest = json.loads((predicted / mid / MANIFEST_NAME).read_text())
        assert manifest["kind"] == "predictions"
        assert manifest["config"] == {"member_id": mid, "batch_size": 8, "device": "cpu",
                                      "predictions_version": 1}
        assert manifest["inputs"]["checkpoint"] == file_sha256(ens / mid / "best.pt")
        assert {k: v for k, v in manifest["inputs"].items() if k != "checkpoint"} == \
            {f"scenarios/{s['name']}": s["sha256"] for s in scenario_manifest["shards"]}
        assert [s["name"] for s in manifest["shards"]] == SHARDS
        assert manifest["num_scenarios"] == 36 and manifest["num_rows"] == 36 * 6
        assert not (predicted / mid / PARTIAL_NAME).exists()
        for shard in manifest["shards"]:
            assert file_sha256(predicted / mid / shard["name"]) == shard["sha256"]
    for name in SHARDS:
        ids = [sc.scenario_id for sc in iter_scenarios(scenarios / name)]
        preds = [read_prediction_shard(predicted / mid / name, T) for mid in MEMBERS]
        for pred, mid in zip(preds, MEMBERS, strict=True):
            assert pred.member_id == mid and pred.scenario_ids == ids
            assert pred.pred_xy_m.shape == (len(ids), 6, T, 2)
            np.testing.assert_allclose(pred.probs.sum(axis=1), 1.0, atol=1e-5)
        chunk = stack_members(preds[::-1], where=name)
        assert chunk.member_ids == MEMBERS and chunk.scenario_ids == ids
        assert chunk.present.all() and chunk.pred_xy_m.shape == (len(ids), 2, 6, T, 2)
        assert not np.array_equal(chunk.pred_xy_m[:, 0], chunk.pred_xy_m[:, 1])


def test_predictions_equal_the_models_own_in_the_focal_frame(ensemble: tuple[Path, Path],
                                                             predicted: Path) -> None:
    ens, scenarios = ensemble
    model, cfg = model_from_checkpoint(ens / MEMBERS[1] / "best.pt")
    store = build_feature_store(list(iter_scenarios(scenarios / SHARDS[2])), cfg.features)
    pred_xy, probs = predict_store(model, store, batch_size=8)
    got = read_prediction_shard(predicted / MEMBERS[1] / SHARDS[2], T)
    np.testing.assert_array_equal(got.pred_xy_m, pred_xy)
    np.testing.assert_array_equal(got.probs, probs)
    np.testing.assert_array_equal(got.origin_xy_m, store.arrays["origin_xy_m"])
    np.testing.assert_array_equal(got.rotation_rad, store.arrays["rotation_rad"])


def test_batched_prediction_matches_per_member_to_rounding(
        tmp_path: Path, ensemble: tuple[Path, Path], predicted: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    ens, scenarios = ensemble
    calls = _record_calls(monkeypatch, "predict_store_batched", lambda models, *_: len(models))
    out = tmp_path / "PRED"
    summaries = predict_ensemble(ens, scenarios, out, batch_size=8, parallel=SERIAL,
                                 batched=True)
    assert [(s.member_id, s.shards_written) for s in summaries] == [(m, 3) for m in MEMBERS]
    assert calls == [2] * len(SHARDS)  # both members in one vmapped forward per shard
    for mid in MEMBERS:
        manifest = json.loads((out / mid / MANIFEST_NAME).read_text())
        assert manifest["config"]["batched"] is True
        for name in SHARDS:
            got = read_prediction_shard(out / mid / name, T)
            want = read_prediction_shard(predicted / mid / name, T)
            assert got.scenario_ids == want.scenario_ids
            np.testing.assert_allclose(got.pred_xy_m, want.pred_xy_m, atol=1e-4)
            np.testing.assert_allclose(got.probs, want.probs, atol=1e-5)
            np.testing.assert_array_equal(got.origin_xy_m, want.origin_xy_m)
    # A batched set is another spec than the per-member one: refused in place.
    with pytest.raises(StaleShardsError):
        predict_ensemble(ens, scenarios, out, batch_size=8, parallel=SERIAL)


@pytest.mark.parametrize("batched", [False, True])
def test_cpu_amp_prediction_is_recorded_and_close_to_float32(
        tmp_path: Path, ensemble: tuple[Path, Path], predicted: Path, batched: bool,
        monkeypatch: pytest.MonkeyPatch) -> None:
    ens, scenarios = ensemble
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: True)  # any CPU can run it
    out = tmp_path / "PRED"
    predict_ensemble(ens, scenarios, out, batch_size=8, parallel=SERIAL, batched=batched,
                     amp=True)
    for mid in MEMBERS:
        assert json.loads((out / mid / MANIFEST_NAME).read_text())["config"]["amp"] is True
        got = read_prediction_shard(out / mid / SHARDS[0], T)
        want = read_prediction_shard(predicted / mid / SHARDS[0], T)
        assert not np.array_equal(got.pred_xy_m, want.pred_xy_m)  # it ran in bfloat16
        # metres: bfloat16 moves this tiny model's trajectories by 0.08-0.11 m at most here
        np.testing.assert_allclose(got.pred_xy_m, want.pred_xy_m, atol=0.25)
        np.testing.assert_allclose(got.probs, want.probs, atol=0.01)
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: False)
    with pytest.raises(ConfigError, match="needs native bfloat16"):
        predict_ensemble(ens, scenarios, tmp_path / "NO", batch_size=8, parallel=SERIAL,
                         amp=True)
    assert not (tmp_path / "NO").exists()


class _Stop(Exception):
    pass


def test_cuda_members_round_robin_over_the_visible_gpus(
        tmp_path: Path, ensemble: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    ens, scenarios = ensemble
    seen: list[tuple[tuple[str, str | None], ...]] = []

    def fake_run(func, jobs, parallel, description):  # type: ignore[no-untyped-def]
        for (job,) in jobs:
            seen.append(tuple((m.member_id, m.device) for m in job.members))
            assert job.device == "cuda"
        raise _Stop  # the jobs are what this test checks; nothing runs on a GPU

    monkeypatch.setattr(predict_module.torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(predict_module, "run_parallel", fake_run)
    with pytest.raises(_Stop):
        predict_ensemble(ens, scenarios, tmp_path / "PRED", batch_size=8, parallel=SERIAL,
                         device="cuda")
    assert seen == [((MEMBERS[0], "cuda:0"), (MEMBERS[1], "cuda:1"))] * len(SHARDS)
    monkeypatch.setattr(predict_module.torch.cuda, "device_count", lambda: 0)
    with pytest.raises(ConfigError, match="no CUDA device"):
        predict_ensemble(ens, scenarios, tmp_path / "PRED2", batch_size=8, parallel=SERIAL,
                         device="cuda")


def test_resume_and_rerun_give_the_same_bytes(tmp_path: Path, ensemble: tuple[Path, Path],
                                              predicted: Path) -> None:
    ens, scenarios = ensemble
    expected = _bytes(predicted)
    # A crash after shard 0 of m00: partial manifest, no shard 1 or 2, no manifest.
    out = tmp_path / "PRED"
    shutil.copytree(predicted, out)
    member = out / MEMBERS[0]
    (member / PARTIAL_NAME).write_text((member / MANIFEST_NAME).read_text())
    for name in (MANIFEST_NAME, SHARDS[1], SHARDS[2]):
        (member / name).unlink()
    kept_mtime = (member / SHARDS[0]).stat().st_mtime_ns
    summaries = predict_ensemble(ens, scenarios, out, batch_size=8, parallel=SERIAL)
    assert [(s.shards_written, s.shards_kept) for s in summaries] == [(2, 1), (0, 3)]
    assert (member / SHARDS[0]).stat().st_mtime_ns == kept_mtime
    assert _bytes(out) == expected
    # From scratch in two loky workers: the same bytes again.
    fresh = tmp_path / "FRESH"
    predict_ensemble(ens, scenarios, fresh, batch_size=8,
                     parallel=ParallelConfig(Backend.LOKY, n_jobs=2))
    assert _bytes(fresh) == expected


def test_stale_set_refused_unless_overwrite(tmp_path: Path, ensemble: tuple[Path, Path],
                                            predicted: Path) -> None:
    ens, scenarios = ensemble
    out = tmp_path / "PRED"
    shutil.copytree(predicted, out)
    with pytest.raises(StaleShardsError, match=rf"member {MEMBERS[0]}: .*config_hash"):
        predict_ensemble(ens, scenarios, out, members=[MEMBERS[0]], batch_size=4,
                         parallel=SERIAL)
    other = write_synthetic(tmp_path / "other", 4, 5)
    with pytest.raises(StaleShardsError, match="inputs"):
        predict_ensemble(ens, other, out, members=[MEMBERS[0]], batch_size=8, parallel=SERIAL)
    summaries = predict_ensemble(ens, other, out, members=[MEMBERS[0]], batch_size=8,
                                 overwrite=True, parallel=SERIAL)
    assert summaries[0].shards_written == 1 and summaries[0].num_scenarios == 4
    assert sorted(p.name for p in (out / MEMBERS[0]).glob("shard-*")) == [SHARDS[0]]


def test_unknown_and_unfinished_members(tmp_path: Path, ensemble: tuple[Path, Path]) -> None:
    ens, scenarios = ensemble
    with pytest.raises(ConfigError, match="no member"):
        predict_ensemble(ens, scenarios, tmp_path / "P", members=["m09-nope"], parallel=SERIAL)
    copy = tmp_path / "ENS"
    shutil.copytree(ens, copy)
    (copy / MEMBERS[1] / "checkpoints/epoch-000.pt").unlink()
    with pytest.raises(CheckpointError, match=f"member {MEMBERS[1]} has not finished"):
        predict_ensemble(copy, scenarios, tmp_path / "P", parallel=SERIAL)
    empty = tmp_path / "empty"  # beside the output: one inside its input is refused first
    empty.mkdir()
    with pytest.raises(ConfigError, match="no ensemble.json"):
        predict_ensemble(empty, scenarios, tmp_path / "P", parallel=SERIAL)


def test_cli_predict(tmp_path: Path, ensemble: tuple[Path, Path], predicted: Path) -> None:
    ens, scenarios = ensemble
    args = ["predict", "--ensemble", str(ens), "--shards", str(scenarios), "--out",
            str(tmp_path / "PRED"), "--members", ",".join(MEMBERS), "--batch-size", "8",
            "--backend", "serial"]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["member", "written", "kept", "scenarios", "seconds"]
    assert [line.split()[:4] for line in lines[1:3]] == [[m, "3", "0", "36"] for m in MEMBERS]
    assert _bytes(tmp_path / "PRED") == _bytes(predicted)
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert [line.split()[:4] for line in again.output.splitlines()[1:3]] == \
        [[m, "0", "3", "36"] for m in MEMBERS]
    bad = CliRunner().invoke(cli, [*args[:-2], "--device", "gpu"])
    assert bad.exit_code == 2 and "expected cpu, cuda or cuda:N" in bad.output
    batched = CliRunner().invoke(cli, [*args[:6], str(tmp_path / "B"), *args[7:], "--batched"],
                                 catch_exceptions=False)
    assert batched.exit_code == 0, batched.output
    for mid in MEMBERS:
        manifest = json.loads((tmp_path / "B" / mid / MANIFEST_NAME).read_text())
        assert manifest["config"]["batched"] is True


# The reader's validation, case by case (guards the vectorised checks in predictions.py).

def _member(num_scenarios: int = 4, mid: str = "m00") -> Predictions:
    rng = np.random.default_rng(0)
    probs = rng.uniform(0.1, 1.0, (num_scenarios, 6)).astype(np.float32)
    return Predictions(mid, [f"s{i}" for i in range(num_scenarios)],
                             rng.normal(size=(num_scenarios, 6, 3, 2)).astype(np.float32),
                             probs / probs.sum(axis=1, keepdims=True),
                             rng.normal(size=(num_scenarios, 2)), rng.normal(size=num_scenarios))


def _replace(table: pa.Table, name: str, values: list) -> pa.Table:
    index = table.schema.get_field_index(name)
    return table.set_column(index, table.schema.field(name),
                            pa.array(values, table.schema.field(name).type))


def _nan_trajectory(table: pa.Table) -> pa.Table:
    flat = pc.list_flatten(table.column("trajectory_xy")).to_numpy().copy()
    flat[(2 * 6 + 3) * 6 + 1] = np.nan
    traj = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 6)
    return table.set_column(table.schema.get_field_index("trajectory_xy"),
                            table.schema.field("trajectory_xy"), traj)


def _scores(table: pa.Table, row: int, value: float) -> pa.Table:
    score = table.column("score").to_pylist()
    score[row] = value
    return _replace(table, "score", score)


def _modes(table: pa.Table) -> pa.Table:
    mode = table.column("mode").to_pylist()
    mode[8] = 1
    return _replace(table, "mode", mode)


def _split(table: pa.Table) -> pa.Table:
    order = list(range(6)) + list(range(12, 18)) + list(range(6, 12)) + list(range(18, 24))
    ids = table.column("scenario_id").to_pylist()
    return _replace(table.take(order), "scenario_id", [ids[i] if i < 18 else "s0"
                                                        for i in order])


CORRUPTIONS = [
    (lambda t: _nan_trajectory(t), PredictionShardError, "scenario s2 mode 3 trajectory holds"),
    (lambda t: _scores(t, 13, -0.1), PredictionShardError, "scenario s2 has a negative"),
    (lambda t: _scores(t, 13, float("nan")), PredictionShardError, "scenario s2 has a negative"),
    (lambda t: _scores(t, 19, 0.9), PredictionShardError, r"scenario s3 scores sum to 1\.\d+"),
    (_modes, PredictionShardError, r"scenario s1 modes are duplicated .*row 8 has mode 1"),
    (_split, PredictionShardError, "scenario s0 rows are split or duplicated"),
    (lambda t: t.take([*range(9), *range(10, 24)]), PredictionShardError,
     "scenario s1 has 5 modes, expected 6"),
    (lambda t: _replace(t, "member_id", ["m00"] * 12 + ["m01"] * 12), PredictionShardError,
     r"holds members \['m00', 'm01'\]"),
    (lambda t: t.slice(0, 0), PredictionShardError, r"holds members \[\]"),
    (lambda t: t.drop_columns(["origin_y_m"]), SchemaError, "missing column 'origin_y_m'"),
    (lambda t: t.set_column(5, pa.field("origin_x_m", pa.float32()),
                            pc.cast(t.column("origin_x_m"), pa.float32())),
     SchemaError, "column 'origin_x_m' has type float"),
    (lambda t: t.replace_schema_metadata({**t.schema.metadata,
                                          b"teachers.predictions_version": b"0"}),
     SchemaVersionError, "predictions version b'0'"),
    (lambda t: t.replace_schema_metadata({**t.schema.metadata,
                                          b"teachers.future_steps": b"4"}),
     SchemaVersionError, "T=b'4' steps, expected T=3"),
]


@pytest.mark.parametrize(("corrupt", "error", "match"), CORRUPTIONS,
                         ids=["nan-xy", "negative-score", "nan-score", "sum", "modes", "split",
                              "missing-mode", "two-members", "empty", "missing-column",
                              "column-type", "version", "horizon"])
def test_reader_rejects_corrupt_shards(tmp_path: Path, corrupt, error, match: str) -> None:
    path = tmp_path / "shard-00000.parquet"
    pq.write_table(corrupt(predictions_to_table(_member())), path)
    with pytest.raises(error, match=match):
        read_prediction_shard(path, 3)


@pytest.mark.parametrize("num_scenarios", [1, 4, 37], ids=["one", "four", "many"])
def test_reader_round_trip(tmp_path: Path, num_scenarios: int) -> None:
    want = _member(num_scenarios)
    write_prediction_shard(tmp_path / "p.parquet", want)
    got = read_prediction_shard(tmp_path / "p.parquet", 3)
    assert got.member_id == want.member_id and got.scenario_ids == want.scenario_ids
    for name in ("pred_xy_m", "probs", "origin_xy_m", "rotation_rad"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_with_the_store_cache_each_shard_is_cut_once_and_the_bytes_are_the_same(
        tmp_path: Path, ensemble: tuple[Path, Path], predicted: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """One member at a time, as the study's stages predict: the second member reuses the cut."""
    from teachers.data.view import store_cache  # noqa: PLC0415 - only this test needs it

    ens, scenarios = ensemble
    builds = _record_calls(monkeypatch, "build_feature_store", lambda *_: 1)
    store_cache.enable()
    out = tmp_path / "PRED"
    for member in MEMBERS:
        predict_ensemble(ens, scenarios, out, members=[member], batch_size=8, parallel=SERIAL)
    assert len(builds) == len(SHARDS)  # the first member's command cut them, the second read
    assert _bytes(out) == _bytes(predicted)
    store_cache.enable(False)
    builds.clear()
    predict_ensemble(ens, scenarios, tmp_path / "OFF", members=[MEMBERS[0]], batch_size=8,
                     parallel=SERIAL)
    assert len(builds) == len(SHARDS)


def test_the_environment_variable_starts_a_process_with_the_store_cache_on() -> None:
    code = "from teachers.data.view import store_cache; print(store_cache.enabled())"
    for value, expected in (("1", "True"), ("", "False"), ("0", "False")):
        env = {**os.environ, "TEACHERS_STORE_CACHE": value}
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, check=True)
        assert done.stdout.strip() == expected, value
