"""The Waymo Open Motion challenge submission: round trips, export from predictions, faults."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.av2_submission import SUBMISSION_SCHEMA
from teachers.data.formats.predictions_arrow import read_prediction_shard
from teachers.data.formats.shards import load_scenarios, shard_paths
from teachers.data.formats.womd_submission import (
    MOTION_PREDICTION,
    SUBMISSION_ENUMS,
    SUBMISSION_MESSAGES,
    WOMD_SUBMISSION_FUTURE_INDEX,
    WomdSubmission,
    WomdSubmissionHeader,
    submission_classes,
)
from teachers.data.sources.womd.adapter import read_scenario_protos
from teachers.data.sources.womd.proto import scenario_class
from teachers.data.sources.womd.tfrecord import record_bytes
from teachers.data.tools.export_submission import export_womd_submission
from teachers.data.tools.import_predictions import ImportFormat, import_predictions
from teachers.data.view.features import to_source
from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    OutputPathError,
    ProtoDecodeError,
)

SID = "637f20cafde22ff8"
#: The sample's tracks to predict, in tracks_to_predict order.
OBJECT_IDS = [2320, 1676, 1675]
#: Modes of the member: more than the six a submission keeps.
K = 8
#: Mode probabilities, per track to predict (rows sum to 1, all distinct).
PROBS = np.array([[0.02, 0.3, 0.05, 0.2, 0.1, 0.15, 0.04, 0.14],
                  [0.4, 0.1, 0.08, 0.07, 0.06, 0.05, 0.04, 0.2],
                  [0.01, 0.02, 0.03, 0.04, 0.1, 0.2, 0.25, 0.35]])

HEADER = WomdSubmissionHeader(
    account_name="someone@example.org", unique_method_name="teachers-ens",
    authors=("A. Author", "B. Author"), affiliation="Example Lab", num_model_parameters="3M",
    description="ensemble teacher", method_link="https://example.org/paper",
    uses_lidar_data=False, uses_camera_data=True, uses_public_model_pretraining=False,
    public_model_names=("none-really",))


@dataclass(frozen=True)
class SplitSet:
    """A WOMD test-split shard set and one member's world-frame predictions on it.

    Attributes:
        shards: The scenario shard set (3 scenarios, no future).
        member: ``PRED/<member_id>`` of K = 8 modes, T = 80.
        world_xy_m: ``[3, K, 80, 2]`` the predictions as imported, world frame.
    """

    shards: Path
    member: Path
    world_xy_m: np.ndarray


def _cut_record(shared_data: Path, steps: int) -> bytes:
    """The sample record, 20 lanes as its map, cut to its first ``steps`` steps."""
    path = shared_data / "womd-sample" / "motion_data_one_scenario.tfrecord"
    ((_, proto),) = list(read_scenario_protos(path))
    small = scenario_class()()
    small.CopyFrom(proto)
    lanes = [f for f in small.map_features if f.WhichOneof("feature_data") == "lane"][:20]
    del small.map_features[:]
    small.map_features.extend(lanes)
    del small.timestamps_seconds[steps:]
    del small.dynamic_map_states[steps:]
    for track in small.tracks:
        del track.states[steps:]
    return record_bytes(small.SerializeToString())


def _run(*args: str) -> Any:
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def _member(shards: Path, root: Path, steps: int, member_id: str,
            keep: int | None = None) -> tuple[Path, np.ndarray]:
    """Import world-frame forecasts of ``steps`` steps for the first ``keep`` scenarios."""
    scenarios = load_scenarios(shards)[:keep]
    rng = np.random.default_rng(7)
    start = np.stack([sc.xy_m[sc.focal_index, sc.history_steps - 1] for sc in scenarios])
    steps_m = rng.normal(scale=0.8, size=(len(scenarios), K, steps, 2))
    world = start[:, None, None, :] + np.cumsum(steps_m, axis=2)
    forecasts = root / f"{member_id}.parquet"
    # The Argoverse 2 layout of any T (its writer writes T = 60 only; its reader reads any T).
    rows = [{"scenario_id": sc.scenario_id, "track_id": sc.focal_track_id,
             "probability": float(PROBS[i, mode]),
             "predicted_trajectory_x": world[i, mode, :, 0].tolist(),
             "predicted_trajectory_y": world[i, mode, :, 1].tolist()}
            for i, sc in enumerate(scenarios) for mode in range(K)]
    pq.write_table(pa.Table.from_pylist(rows, schema=SUBMISSION_SCHEMA), forecasts)
    summary = import_predictions(forecasts, ImportFormat.AV2, shards, root / "pred", member_id,
                                 allow_missing=keep is not None)
    return summary.member_dir, world


@pytest.fixture(scope="module")
def test_split(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> SplitSet:
    root = tmp_path_factory.mktemp("womd-test-split")
    record = root / "testing.tfrecord-00000-of-00150"
    record.write_bytes(_cut_record(shared_data, 11))
    shards = root / "shards"
    result = _run("data", "import", "womd", str(record), "--out", str(shards))
    assert result.exit_code == 0, result.output
    member, world = _member(shards, root, 80, "m")
    return SplitSet(shards, member, world)


def _header_args(header: WomdSubmissionHeader = HEADER) -> list[str]:
    args = ["--account-name", header.account_name, "--method-name", header.unique_method_name,
            "--affiliation", header.affiliation, "--num-model-parameters",
            header.num_model_parameters, "--description", header.description,
            "--method-link", header.method_link]
    for author in header.authors:
        args += ["--author", author]
    for name in header.public_model_names:
        args += ["--public-model-name", name]
    flags = {"--uses-lidar-data": header.uses_lidar_data,
             "--uses-camera-data": header.uses_camera_data,
             "--uses-public-model-pretraining": header.uses_public_model_pretraining}
    return args + [flag for flag, on in flags.items() if on]


# ----------------------------------------------------------------------------- schema


#: Field numbers of the official motion_submission.proto, one row per message.
OFFICIAL_NUMBERS = {
    "Trajectory": {"center_x": 2, "center_y": 3},
    "ScoredTrajectory": {"trajectory": 1, "confidence": 2},
    "SingleObjectPrediction": {"object_id": 1, "trajectories": 2},
    "PredictionSet": {"predictions": 1},
    "ObjectTrajectory": {"object_id": 1, "trajectory": 2},
    "ScoredJointTrajectory": {"trajectories": 2, "confidence": 3},
    "JointPrediction": {"joint_trajectories": 1},
    "ChallengeScenarioPredictions": {"scenario_id": 1, "single_predictions": 2,
                                     "joint_prediction": 3},
    "MotionChallengeSubmission": {
        "account_name": 3, "unique_method_name": 4, "authors": 5, "affiliation": 6,
        "description": 7, "method_link": 8, "submission_type": 2, "uses_lidar_data": 9,
        "uses_camera_data": 10, "uses_public_model_pretraining": 11, "public_model_names": 13,
        "num_model_parameters": 12, "scenario_predictions": 1},
}


@pytest.mark.parametrize("message", sorted(OFFICIAL_NUMBERS), ids=str)
def test_schema_field_numbers(message: str) -> None:
    descriptor = submission_classes()[message].DESCRIPTOR
    assert {f.name: f.number for f in descriptor.fields} == OFFICIAL_NUMBERS[message]
    assert set(SUBMISSION_MESSAGES) == set(OFFICIAL_NUMBERS)


def test_schema_details() -> None:
    classes = submission_classes()
    trajectory = classes["Trajectory"].DESCRIPTOR
    assert all(f.GetOptions().packed for f in trajectory.fields)
    oneof = classes["ChallengeScenarioPredictions"].DESCRIPTOR.oneofs_by_name["prediction_set"]
    assert [f.name for f in oneof.fields] == ["single_predictions", "joint_prediction"]
    enum = classes["MotionChallengeSubmission"].DESCRIPTOR.enum_types_by_name["SubmissionType"]
    assert [(v.name, v.number) for v in enum.values] == \
        SUBMISSION_ENUMS["MotionChallengeSubmission.SubmissionType"]
    assert enum.values_by_name["MOTION_PREDICTION"].number == MOTION_PREDICTION
    np.testing.assert_array_equal(WOMD_SUBMISSION_FUTURE_INDEX + 11, np.arange(15, 91, 5))


# ----------------------------------------------------------------------------- round trips


def _submission(seed: int = 0, modes: int = 6) -> WomdSubmission:
    rng = np.random.default_rng(seed)
    return WomdSubmission(HEADER, ["scn-a", "scn-b", "scn-a"], [17, 42, -3],
                          rng.normal(scale=50.0, size=(3, modes, 16, 2)) + 3000.0,
                          rng.uniform(size=(3, modes)))


def test_format_round_trip(tmp_path: Path) -> None:
    sub = _submission()
    path = tmp_path / "out" / "submission.binproto"
    sub.write(path)
    back = WomdSubmission.read(path)
    assert back.header == HEADER
    # Rows come back grouped by scenario, in order of each scenario's first row.
    order = [0, 2, 1]
    assert back.scenario_ids == ["scn-a", "scn-a", "scn-b"]
    assert back.object_ids == [17, -3, 42]
    np.testing.assert_array_equal(back.pred_xy_m, sub.pred_xy_m[order])
    np.testing.assert_array_equal(back.confidences, sub.confidences[order])
    assert [p.name for p in path.parent.iterdir()] == ["submission.binproto"]  # no temp files
    # Its bytes are the format object's: what the reader gives back, written again.
    assert back.to_bytes() == path.read_bytes()


def test_export_round_trip_every_field(test_split: SplitSet, tmp_path: Path) -> None:
    out = tmp_path / "submission.binproto"
    result = _run("predictions", "export", str(test_split.member), "--shards",
                  str(test_split.shards), "--womd-submission", str(out), *_header_args())
    assert result.exit_code == 0, result.output
    assert f"wrote 3 tracks to predict to {out}" in result.output
    message = submission_classes()["MotionChallengeSubmission"]()
    message.ParseFromString(out.read_bytes())
    for name in ("account_name", "unique_method_name", "affiliation", "description",
                 "method_link", "num_model_parameters", "uses_lidar_data", "uses_camera_data",
                 "uses_public_model_pretraining"):
        assert message.HasField(name), name  # the challenge requires the flags to be set
        assert getattr(message, name) == getattr(HEADER, name), name
    assert list(message.authors) == list(HEADER.authors)
    assert list(message.public_model_names) == list(HEADER.public_model_names)
    assert message.submission_type == MOTION_PREDICTION
    (entry,) = message.scenario_predictions
    assert entry.scenario_id == SID and entry.WhichOneof("prediction_set") == "single_predictions"
    objects = entry.single_predictions.predictions
    assert [p.object_id for p in objects] == OBJECT_IDS
    (shard,) = shard_paths(test_split.member)
    pred = read_prediction_shard(shard, 80)
    for i, single in enumerate(objects):
        # Six modes, the most probable first, each with its probability as its confidence.
        order = np.argsort(-PROBS[i])[:6]
        assert [t.confidence for t in single.trajectories] == \
            np.float32(PROBS[i][order]).tolist()
        world = to_source(pred.pred_xy_m[i].astype(np.float64), pred.origin_xy_m[i],
                          float(pred.rotation_rad[i]))
        # The member's own modes, in its own order (the import may reorder them).
        member_order = np.argsort(-pred.probs[i], kind="stable")[:6]
        for scored, mode, own in zip(single.trajectories, order, member_order, strict=True):
            xy = np.stack([scored.trajectory.center_x, scored.trajectory.center_y], axis=1)
            expected = world[own, WOMD_SUBMISSION_FUTURE_INDEX]
            np.testing.assert_array_equal(xy, expected.astype(np.float32))
            # And the forecasts as given, to the precision of the member's float32 frame.
            np.testing.assert_allclose(xy, test_split.world_xy_m[i, mode, 4::5], atol=2e-3)
    back = WomdSubmission.read(out)
    assert back.header == HEADER and back.scenario_ids == [SID] * 3
    assert back.object_ids == OBJECT_IDS and back.pred_xy_m.shape == (3, 6, 16, 2)
    np.testing.assert_array_equal(back.confidences,
                                  np.float32(-np.sort(-PROBS, axis=1)[:, :6]))


# ----------------------------------------------------------------------------- faults


def _with(**override: Any) -> dict[str, Any]:
    sub = _submission()
    args = {"header": HEADER, "scenario_ids": sub.scenario_ids, "object_ids": sub.object_ids,
            "pred_xy_m": sub.pred_xy_m, "confidences": sub.confidences}
    return {**args, **override}


BAD_SUBMISSIONS = [
    (_with(pred_xy_m=np.zeros((3, 7, 16, 2)), confidences=np.zeros((3, 7))), InputFormatError,
     "K=7"),
    (_with(pred_xy_m=np.zeros((3, 6, 15, 2))), HorizonMismatchError, "T=16"),
    (_with(confidences=np.zeros((3, 5))), InputFormatError, "confidences"),
    (_with(pred_xy_m=np.full((3, 6, 16, 2), np.nan)), InvalidValueError, "NaN"),
    (_with(object_ids=[17, 42, 2**31]), InvalidValueError, "int32"),
    (_with(object_ids=[17, 42, "3"]), InvalidValueError, "int32"),
    (_with(scenario_ids=["scn-a", "", "scn-a"]), InvalidValueError, "scenario_ids"),
    (_with(object_ids=[17, 42, 17]), DuplicateIdError, "scenario scn-a: object 17"),
    (_with(object_ids=[17]), InputFormatError, "object_ids"),
]


@pytest.mark.parametrize(("args", "error", "match"), BAD_SUBMISSIONS,
                         ids=["too-many-modes", "wrong-horizon", "confidence-shape", "nan",
                              "object-id-overflow", "object-id-text", "empty-scenario-id",
                              "duplicate", "id-count"])
def test_bad_submissions_raise_named_errors(args: dict[str, Any], error: type[Exception],
                                            match: str) -> None:
    with pytest.raises(error, match=match):
        WomdSubmission(**args)


def _header(**override: Any) -> dict[str, Any]:
    fields = {name: getattr(HEADER, name) for name in HEADER.__dataclass_fields__}
    return {**fields, **override}


@pytest.mark.parametrize(("fields", "match"), [
    (_header(account_name=""), "account_name"),
    (_header(unique_method_name="  "), "unique_method_name"),
    (_header(authors=()), "no authors"),
    (_header(authors=("A", "")), "authors"),
    (_header(num_model_parameters="200k"), "num_model_parameters"),
    (_header(num_model_parameters="1.5M"), "num_model_parameters"),
    (_header(num_model_parameters="0"), "num_model_parameters"),
    (_header(num_model_parameters="200K"), None),
    (_header(num_model_parameters="12345"), None),
    (_header(description="", method_link="", public_model_names=()), None),
], ids=["no-account", "blank-method", "no-authors", "empty-author", "lowercase-suffix",
        "decimal", "zero", "ok-200K", "ok-no-suffix", "ok-optional-empty"])
def test_header_checks(fields: dict[str, Any], match: str | None) -> None:
    if match is None:
        assert WomdSubmissionHeader(**fields).num_model_parameters == fields[
            "num_model_parameters"]
    else:
        with pytest.raises(InvalidValueError, match=match):
            WomdSubmissionHeader(**fields)


def _interaction() -> bytes:
    message = _submission().to_message()
    message.scenario_predictions[0].joint_prediction.SetInParent()
    return bytes(message.SerializeToString())


def _short_trajectory() -> bytes:
    message = _submission().to_message()
    del message.scenario_predictions[0].single_predictions.predictions[0].trajectories[
        2].trajectory.center_y[-1]
    return bytes(message.SerializeToString())


def _ragged_modes() -> bytes:
    message = _submission().to_message()
    del message.scenario_predictions[1].single_predictions.predictions[0].trajectories[-1]
    return bytes(message.SerializeToString())


def _interaction_type() -> bytes:
    message = _submission().to_message()
    message.submission_type = 2
    return bytes(message.SerializeToString())


@pytest.mark.parametrize(("data", "error", "match"), [
    (b"\xff\xff\xff\xff", ProtoDecodeError, "not a waymo.open_dataset.MotionChallenge"),
    (_interaction(), InputFormatError, "scenario scn-a holds no single_predictions"),
    (_interaction_type(), InputFormatError, "submission_type 2"),
    (_short_trajectory(), HorizonMismatchError, "object 17 has a trajectory of 16 x and 15 y"),
    (_ragged_modes(), InputFormatError, r"objects hold \[5, 6\] trajectories"),
], ids=["garbage", "joint-prediction", "interaction-type", "short-trajectory", "ragged-modes"])
def test_bad_files_name_the_file(tmp_path: Path, data: bytes, error: type[Exception],
                                 match: str) -> None:
    path = tmp_path / "bad.binproto"
    path.write_bytes(data)
    with pytest.raises(error, match=match) as info:
        WomdSubmission.read(path)
    assert str(path) in str(info.value)


def test_export_refusals(test_split: SplitSet, shared_data: Path, tmp_path: Path) -> None:
    shards, member = test_split.shards, test_split.member
    for inside in (member / "submission.binproto", shards / "shard-00000.parquet", member):
        with pytest.raises(OutputPathError, match="input"):
            export_womd_submission(member, shards, inside, HEADER)
    assert sorted(p.name for p in member.iterdir()) == ["manifest.json", "shard-00000.parquet"]
    partial, _ = _member(shards, tmp_path, 80, "partial", keep=2)
    with pytest.raises(DanglingReferenceError, match=f"1 of the 3 scenarios .*{SID}/1675"):
        export_womd_submission(partial, shards, tmp_path / "partial.binproto", HEADER)
    record = tmp_path / "short.tfrecord"
    record.write_bytes(_cut_record(shared_data, 11))
    short_shards = tmp_path / "short-shards"
    assert _run("data", "import", "womd", str(record), "--out", str(short_shards),
                "--future-steps", "60").exit_code == 0
    short, _ = _member(short_shards, tmp_path, 60, "short")
    with pytest.raises(HorizonMismatchError, match="T=60 steps, a WOMD submission needs T=80"):
        export_womd_submission(short, short_shards, tmp_path / "short.binproto", HEADER)
    assert not list(tmp_path.glob("*.binproto"))


def _without(args: list[str], option: str) -> list[str]:
    """``args`` less every ``option VALUE`` pair."""
    out, skip = [], False
    for arg in args:
        if skip or arg == option:
            skip = not skip
            continue
        out.append(arg)
    return out


@pytest.mark.parametrize(("args", "needle"), [
    ([], "exactly one of --av2-submission and --womd-submission"),
    (["--womd-submission", "{tmp}/a", "--av2-submission", "{tmp}/b"], "exactly one"),
    (["--womd-submission", "{tmp}/a", *_header_args()[2:]], "needs --account-name"),
    (["--womd-submission", "{tmp}/a", *_without(_header_args(), "--author")],
     "needs --author"),
    (["--av2-submission", "{tmp}/a.parquet", "--account-name", "x"], "--account-name is a "
     "--womd-submission option"),
    (["--womd-submission", "{tmp}/a", *_header_args(), "--num-model-parameters", "lots"],
     "num_model_parameters is 'lots'"),
], ids=["neither", "both", "no-account", "no-author", "header-on-av2", "bad-parameter-count"])
def test_cli_usage_errors(test_split: SplitSet, tmp_path: Path, args: list[str],
                          needle: str) -> None:
    result = CliRunner().invoke(cli, ["predictions", "export", str(test_split.member),
                                      "--shards", str(test_split.shards),
                                      *(a.format(tmp=tmp_path) for a in args)])
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert not list(tmp_path.iterdir())
