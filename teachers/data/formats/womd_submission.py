"""The Waymo Open Motion challenge submission, one self-checking type, without TensorFlow.

The file is one serialized ``waymo.open_dataset.MotionChallengeSubmission`` (the official
``motion_submission.proto``, proto2; its schema is transcribed in :data:`SUBMISSION_MESSAGES`
and built at run time as :mod:`teachers.data.sources.womd.proto` builds the Scenario schema)::

    MotionChallengeSubmission
      account_name, unique_method_name, authors[], affiliation, description, method_link
      submission_type = MOTION_PREDICTION
      uses_lidar_data, uses_camera_data, uses_public_model_pretraining   (always written)
      public_model_names[], num_model_parameters ("200K", "12M", ...)
      scenario_predictions[]: ChallengeScenarioPredictions
        scenario_id                         the record's scenario_id
        single_predictions.predictions[]:   SingleObjectPrediction, one per track to predict
          object_id                         the track's id (not its index)
          trajectories[]:                   ScoredTrajectory, up to 6
            confidence                      float
            trajectory.center_x[16], center_y[16]   world frame, metres, float

The 16 positions are 2 Hz over 8 s: scenario steps 15, 20, ..., 90, that is steps 4, 9, ...,
79 of an 80-step future after current_time_index 10 (:data:`WOMD_SUBMISSION_FUTURE_INDEX`).
Only the motion challenge is written (``joint_prediction``, the interaction challenge's, is in
the schema so such files parse, and is refused by :meth:`WomdSubmission.from_bytes`).

:class:`WomdSubmission` holds the header (:class:`WomdSubmissionHeader`) and ``S`` (scenario,
object) rows of ``K`` modes each, validated when constructed; :meth:`WomdSubmission.write`
writes the file atomically, scenarios in order of their first row, objects and modes in the
given order; :meth:`WomdSubmission.read` reads one back (its modes must be as many for every
object).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError

from teachers.data.formats.protobuf_schema import (
    WAYMO_PACKAGE as PACKAGE,
)
from teachers.data.formats.protobuf_schema import (
    build_file_descriptor,
    build_message_classes,
)
from teachers.data.formats.shards import atomic_write_bytes
from teachers.errors import (
    DuplicateIdError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    ProtoDecodeError,
)

#: Name of the file in its private pool (not the official path, so it never clashes).
SUBMISSION_FILE_NAME = "teachers/womd/motion_submission.proto"

#: Modes the challenge scores per object; any past the sixth are discarded by it.
WOMD_SUBMISSION_MODES = 6
#: Positions of a submitted trajectory: 8 s at 2 Hz.
WOMD_SUBMISSION_STEPS = 16
#: Future steps a submission is cut from: 8 s at 10 Hz after current_time_index 10.
WOMD_SUBMISSION_FUTURE_STEPS = 80
#: Indices into that future of the submitted positions: scenario steps 15, 20, ..., 90.
WOMD_SUBMISSION_FUTURE_INDEX = np.arange(4, WOMD_SUBMISSION_FUTURE_STEPS, 5)
#: The current_time_index those scenario steps assume.
WOMD_SUBMISSION_CURRENT_INDEX = 10
#: The rate of the tracks a submission samples, Hz (Waymo Open Motion records 10 Hz).
WOMD_SUBMISSION_TRACK_RATE_HZ = 10.0
MOTION_PREDICTION = 1

_INT32 = (-(2**31), 2**31 - 1)
#: ``num_model_parameters``: an integer and a multiplier suffix, as the proto asks ("200K").
_NUM_PARAMETERS = re.compile(r"[1-9][0-9]*[KMBT]?")

#: ``"<Message>.<Enum>"`` -> values, as in motion_submission.proto.
SUBMISSION_ENUMS: dict[str, list[tuple[str, int]]] = {
    "MotionChallengeSubmission.SubmissionType": [
        ("UNKNOWN", 0), ("MOTION_PREDICTION", MOTION_PREDICTION), ("INTERACTION_PREDICTION", 2)],
}

#: Message -> fields, in the layout of :data:`teachers.data.sources.womd.proto.MESSAGES`.
SUBMISSION_MESSAGES: dict[str, list[tuple[Any, ...]]] = {
    "Trajectory": [("center_x", 2, "packed float"), ("center_y", 3, "packed float")],
    "ScoredTrajectory": [("trajectory", 1, "Trajectory"), ("confidence", 2, "float")],
    "SingleObjectPrediction": [("object_id", 1, "int32"),
                               ("trajectories", 2, "repeated ScoredTrajectory")],
    "PredictionSet": [("predictions", 1, "repeated SingleObjectPrediction")],
    "ObjectTrajectory": [("object_id", 1, "int32"), ("trajectory", 2, "Trajectory")],
    "ScoredJointTrajectory": [("trajectories", 2, "repeated ObjectTrajectory"),
                              ("confidence", 3, "float")],
    "JointPrediction": [("joint_trajectories", 1, "repeated ScoredJointTrajectory")],
    "ChallengeScenarioPredictions": [
        ("scenario_id", 1, "string"),
        ("single_predictions", 2, "PredictionSet", "prediction_set"),
        ("joint_prediction", 3, "JointPrediction", "prediction_set"),
    ],
    "MotionChallengeSubmission": [
        ("account_name", 3, "string"), ("unique_method_name", 4, "string"),
        ("authors", 5, "repeated string"), ("affiliation", 6, "string"),
        ("description", 7, "string"), ("method_link", 8, "string"),
        ("submission_type", 2, "MotionChallengeSubmission.SubmissionType"),
        ("uses_lidar_data", 9, "bool"), ("uses_camera_data", 10, "bool"),
        ("uses_public_model_pretraining", 11, "bool"),
        ("public_model_names", 13, "repeated string"),
        ("num_model_parameters", 12, "string"),
        ("scenario_predictions", 1, "repeated ChallengeScenarioPredictions"),
    ],
}


@functools.cache
def submission_classes() -> dict[str, Any]:
    """Message name (``MotionChallengeSubmission``, ...) -> its class, built once per process."""
    return build_message_classes(build_file_descriptor(
        SUBMISSION_FILE_NAME, PACKAGE, SUBMISSION_MESSAGES, SUBMISSION_ENUMS))


@dataclass(frozen=True)
class WomdSubmissionHeader:
    """Who made a submission and how: the header fields of ``MotionChallengeSubmission``.

    Attributes:
        account_name: The e-mail registered at waymo.com/open, non-empty.
        unique_method_name: Short, unique method name (the leaderboard keeps the latest
            result per method), non-empty.
        authors: The authors, at least one, each non-empty.
        affiliation: The authors' affiliation, non-empty.
        num_model_parameters: Parameter count as an integer and a suffix of K, M, B, T
            (``"200K"``); required by the challenge.
        description: A brief description of the method (may be empty).
        method_link: Link to a paper or page describing the method (may be empty).
        uses_lidar_data: The model reads the dataset's lidar data.
        uses_camera_data: The model reads the dataset's camera data.
        uses_public_model_pretraining: The model was pre-trained with public LLM/VLMs.
        public_model_names: Names and configurations of the public models used.

    Raises:
        InvalidValueError: From :meth:`validate`.
    """

    account_name: str
    unique_method_name: str
    authors: tuple[str, ...]
    affiliation: str
    num_model_parameters: str
    description: str = ""
    method_link: str = ""
    uses_lidar_data: bool = False
    uses_camera_data: bool = False
    uses_public_model_pretraining: bool = False
    public_model_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "authors", tuple(self.authors))
        object.__setattr__(self, "public_model_names", tuple(self.public_model_names))
        self.validate()

    def validate(self) -> None:
        """Check the required fields are set and well formed.

        Raises:
            InvalidValueError: An empty required field, no authors, an empty author or model
                name, or a ``num_model_parameters`` not like ``"200K"``.
        """
        for name in ("account_name", "unique_method_name", "affiliation"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise InvalidValueError(f"submission header: {name} is {value!r}, expected "
                                        "non-empty text")
        for name in ("authors", "public_model_names"):
            values = getattr(self, name)
            if not all(isinstance(v, str) and v.strip() for v in values):
                raise InvalidValueError(f"submission header: {name} {list(values)!r}, expected "
                                        "non-empty texts")
        if not self.authors:
            raise InvalidValueError("submission header: no authors, expected at least one")
        if not isinstance(self.num_model_parameters, str) or not _NUM_PARAMETERS.fullmatch(
                self.num_model_parameters):
            raise InvalidValueError(f"submission header: num_model_parameters is "
                                    f"{self.num_model_parameters!r}, expected an integer and a "
                                    "suffix of K, M, B, T, e.g. '200K'")


@dataclass(frozen=True, eq=False)
class WomdSubmission:
    """A motion-challenge submission: ``S`` (scenario, object) rows of ``K`` modes each.

    Attributes:
        header: Who made it and how.
        scenario_ids: ``S`` record scenario ids, non-empty; a scenario's rows may be apart.
        object_ids: ``S`` track ids, int32; (scenario, object) pairs are unique.
        pred_xy_m: ``[S, K, 16, 2]`` float32 world-frame positions, metres, finite,
            ``1 <= K <= 6``, at scenario steps 15, 20, ..., 90.
        confidences: ``[S, K]`` float32 mode confidences, finite.

    Raises:
        InputFormatError: From :meth:`validate`.
    """

    header: WomdSubmissionHeader
    scenario_ids: list[str]
    object_ids: list[int]
    pred_xy_m: np.ndarray
    confidences: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenario_ids", list(self.scenario_ids))
        object.__setattr__(self, "object_ids", list(self.object_ids))
        object.__setattr__(self, "pred_xy_m", np.asarray(self.pred_xy_m, np.float32))
        object.__setattr__(self, "confidences", np.asarray(self.confidences, np.float32))
        self.validate()

    def validate(self) -> None:
        """Check shapes, ids and values; messages name the scenario and object.

        Raises:
            InputFormatError: Arrays of disagreeing shapes, no modes or more than six.
            HorizonMismatchError: Trajectories of another step count than 16.
            InvalidValueError: An empty id, an object id outside int32, NaN/inf.
            DuplicateIdError: A (scenario, object) pair twice.
        """
        pred, conf = self.pred_xy_m, self.confidences
        if pred.ndim != 4 or pred.shape[-1] != 2:
            raise InputFormatError(f"pred_xy_m has shape {pred.shape}, expected [S, K, T, 2]")
        num, modes, steps = pred.shape[:3]
        if num and not 1 <= modes <= WOMD_SUBMISSION_MODES:
            raise InputFormatError(f"pred_xy_m has K={modes} modes, expected 1 .. "
                                   f"{WOMD_SUBMISSION_MODES}")
        if steps != WOMD_SUBMISSION_STEPS:
            raise HorizonMismatchError(f"pred_xy_m has T={steps} positions, a WOMD submission "
                                       f"needs T={WOMD_SUBMISSION_STEPS} (8 s at 2 Hz)")
        if conf.shape != (num, modes):
            raise InputFormatError(f"confidences has shape {conf.shape}, expected [S, K] = "
                                   f"{[num, modes]}")
        for name, ids in (("scenario_ids", self.scenario_ids), ("object_ids", self.object_ids)):
            if len(ids) != num:
                raise InputFormatError(f"{name}: {len(ids)} ids, expected S={num}")
        for i, (sid, oid) in enumerate(zip(self.scenario_ids, self.object_ids, strict=True)):
            if not isinstance(sid, str) or not sid:
                raise InvalidValueError(f"scenario_ids: entry {i} is {sid!r}, expected a "
                                        "non-empty str")
            if (isinstance(oid, bool) or not isinstance(oid, int | np.integer)
                    or not _INT32[0] <= oid <= _INT32[1]):
                raise InvalidValueError(f"scenario {sid}: object id {oid!r}, expected an int32 "
                                        "track id")
        pairs = list(zip(self.scenario_ids, self.object_ids, strict=True))
        if len(set(pairs)) != len(pairs):
            sid, oid = next(p for p in pairs if pairs.count(p) > 1)
            raise DuplicateIdError(f"scenario {sid}: object {oid} occurs twice, expected each "
                                   "(scenario, object) once")
        finite = np.isfinite(pred).all(axis=(1, 2, 3)) & np.isfinite(conf).all(axis=1)
        if not finite.all():
            i = int(np.argmin(finite))
            raise InvalidValueError(f"scenario {self.scenario_ids[i]}: object "
                                    f"{self.object_ids[i]} has NaN or inf in its trajectories "
                                    "or confidences, expected finite values")

    def to_message(self) -> Any:
        """The ``MotionChallengeSubmission`` message (every header field set explicitly)."""
        header = self.header
        message = submission_classes()["MotionChallengeSubmission"]()
        message.account_name = header.account_name
        message.unique_method_name = header.unique_method_name
        message.authors.extend(header.authors)
        message.affiliation = header.affiliation
        message.description = header.description
        message.method_link = header.method_link
        message.submission_type = MOTION_PREDICTION
        message.uses_lidar_data = header.uses_lidar_data
        message.uses_camera_data = header.uses_camera_data
        message.uses_public_model_pretraining = header.uses_public_model_pretraining
        message.public_model_names.extend(header.public_model_names)
        message.num_model_parameters = header.num_model_parameters
        by_scenario: dict[str, Any] = {}
        for i, sid in enumerate(self.scenario_ids):
            if sid not in by_scenario:
                entry = message.scenario_predictions.add(scenario_id=sid)
                entry.single_predictions.SetInParent()  # the oneof is set even without objects
                by_scenario[sid] = entry.single_predictions
            single = by_scenario[sid].predictions.add(object_id=int(self.object_ids[i]))
            for mode in range(self.pred_xy_m.shape[1]):
                scored = single.trajectories.add(confidence=float(self.confidences[i, mode]))
                scored.trajectory.center_x.extend(self.pred_xy_m[i, mode, :, 0].tolist())
                scored.trajectory.center_y.extend(self.pred_xy_m[i, mode, :, 1].tolist())
        return message

    def to_bytes(self) -> bytes:
        """The serialized ``MotionChallengeSubmission``."""
        return bytes(self.to_message().SerializeToString())

    def write(self, path: Path) -> None:
        """Write the serialized submission to ``path`` atomically (parents are created)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, where: str = "submission") -> WomdSubmission:
        """Parse a serialized ``MotionChallengeSubmission`` of the motion challenge.

        Args:
            data: The message.
            where: File name for messages.

        Returns:
            The submission, validated.

        Raises:
            ProtoDecodeError: The bytes are not such a message.
            InputFormatError: Not a motion-prediction submission, an interaction prediction,
                objects of differing mode counts or trajectories of differing lengths, or any
                fault of :meth:`validate` and :meth:`WomdSubmissionHeader.validate`.
        """
        message = submission_classes()["MotionChallengeSubmission"]()
        try:
            message.ParseFromString(data)
        except DecodeError as err:
            raise ProtoDecodeError(f"{where}: {len(data)} bytes that are not a "
                                   f"{PACKAGE}.MotionChallengeSubmission ({err})") from err
        if message.submission_type != MOTION_PREDICTION:
            raise InputFormatError(f"{where}: submission_type {message.submission_type}, "
                                   f"expected MOTION_PREDICTION ({MOTION_PREDICTION})")
        header = WomdSubmissionHeader(
            account_name=message.account_name, unique_method_name=message.unique_method_name,
            authors=tuple(message.authors), affiliation=message.affiliation,
            num_model_parameters=message.num_model_parameters,
            description=message.description, method_link=message.method_link,
            uses_lidar_data=message.uses_lidar_data, uses_camera_data=message.uses_camera_data,
            uses_public_model_pretraining=message.uses_public_model_pretraining,
            public_model_names=tuple(message.public_model_names))
        scenario_ids: list[str] = []
        object_ids: list[int] = []
        rows: list[list[list[list[float]]]] = []
        confidences: list[list[float]] = []
        for entry in message.scenario_predictions:
            if entry.WhichOneof("prediction_set") != "single_predictions":
                raise InputFormatError(f"{where}: scenario {entry.scenario_id} holds no "
                                       "single_predictions, expected the motion challenge's")
            for single in entry.single_predictions.predictions:
                scenario_ids.append(entry.scenario_id)
                object_ids.append(int(single.object_id))
                modes = []
                for scored in single.trajectories:
                    xs, ys = list(scored.trajectory.center_x), list(scored.trajectory.center_y)
                    if len(xs) != len(ys) or len(xs) != WOMD_SUBMISSION_STEPS:
                        raise HorizonMismatchError(
                            f"{where}: scenario {entry.scenario_id} object {single.object_id} "
                            f"has a trajectory of {len(xs)} x and {len(ys)} y positions, "
                            f"expected {WOMD_SUBMISSION_STEPS} each")
                    modes.append([xs, ys])
                rows.append(modes)
                confidences.append([float(s.confidence) for s in single.trajectories])
        counts = {len(modes) for modes in rows}
        if len(counts) > 1:
            raise InputFormatError(f"{where}: objects hold {sorted(counts)} trajectories, "
                                   "expected as many for every object")
        num_modes = counts.pop() if counts else 1
        pred = np.asarray(rows, np.float32).reshape(
            len(rows), num_modes, 2, WOMD_SUBMISSION_STEPS).transpose(0, 1, 3, 2)
        conf = np.asarray(confidences, np.float32).reshape(len(rows), num_modes)
        try:
            return cls(header, scenario_ids, object_ids, pred, conf)
        except InputFormatError as err:
            raise type(err)(f"{where}: {err}") from err

    @classmethod
    def read(cls, path: Path) -> WomdSubmission:
        """Read a submission file written by :meth:`write` or any other writer.

        Raises:
            InputFormatError: Unreadable, or any fault of :meth:`from_bytes`.
        """
        try:
            data = path.read_bytes()
        except OSError as err:
            raise InputFormatError(f"{path}: cannot read ({err})") from err
        return cls.from_bytes(data, str(path))
