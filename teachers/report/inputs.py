"""What a report reads: an evaluation's table, runs' training curves, every model's predictions.

Plumbing only: files in, arrays out, every array aligned with the scenarios of the report's
shard set and in the focal agent frame of its reference window (the frame models predict in).

* ``EVAL/metrics.json`` (``teachers evaluate``): the table and the Fig. 4 curves;
* ``RUN/metrics.csv`` (``teachers train``, one per member and the student): training curves;
* ``PRED/<member>/shard-*.parquet`` (``teachers predict`` on the report's split): the members;
* ``TARGETS`` (``teachers cluster`` on that split): the teacher targets;
* ``STUDENT/best.pt``: the student, run here on the split (evaluate keeps no per-scenario
  numbers).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from teachers.data.formats.paths import check_utf8_path
from teachers.data.formats.scenario import Scenario
from teachers.data.view.dataset import FeatureStore, build_feature_store
from teachers.data.view.features import FeatureConfig, to_frame, to_source
from teachers.errors import InputFormatError, MissingInputError, PredictionShardError
from teachers.evaluate import BASELINE_ROWS


@dataclass(frozen=True)
class RunCurves:
    """One training run's ``metrics.csv``.

    Attributes:
        name: The run directory's name.
        role: ``"member"`` or ``"student"``.
        epochs: Epoch numbers, as the file counts them (from 0).
        columns: Column name -> one value per epoch (NaN where the row has none).
    """

    name: str
    role: str
    epochs: tuple[int, ...]
    columns: dict[str, tuple[float, ...]]


@dataclass(frozen=True, eq=False)
class ModelOutputs:
    """One model's predictions of the report's ``S`` scenarios.

    Attributes:
        name: Display name (the evaluation table's row name where there is one).
        role: ``"member"``, ``"teachers"`` or ``"student"``.
        pred_xy_m: ``[S, K, T, 2]`` float64, focal agent frame, metres.
        probs: ``[S, K]`` float64 mode probabilities (0 in padded slots).
        mode_valid: ``[S, K]`` bool, real modes (False: a padded teacher slot).
    """

    name: str
    role: str
    pred_xy_m: np.ndarray
    probs: np.ndarray
    mode_valid: np.ndarray


@dataclass(frozen=True, eq=False)
class ReportInputs:
    """Everything a report page is made of.

    Attributes:
        split: Name of the evaluated shard set (its directory name).
        shards: The shard set.
        scenarios: Its ``S`` scenarios, in order.
        store: Their features (ground truth ``future_xy_m [S, T, 2]``, lanes, frames).
        evaluation: The contents of ``metrics.json``.
        row_roles: Evaluation row name -> ``"baseline"``, ``"member"``, ``"student"`` or
            ``"teachers"``.
        curves: Training curves of every run given.
        models: Members, then the teachers, then the student (those given).
    """

    split: str
    shards: Path
    scenarios: list[Scenario]
    store: FeatureStore
    evaluation: dict[str, Any]
    row_roles: dict[str, str]
    curves: tuple[RunCurves, ...]
    models: tuple[ModelOutputs, ...]


def read_evaluation(eval_dir: Path) -> dict[str, Any]:
    """``EVAL/metrics.json`` as written by ``teachers evaluate``.

    Raises:
        MissingInputError: No ``metrics.json``.
        InputFormatError: Not JSON, or without its ``rows`` table.
    """
    path = eval_dir / "metrics.json"
    if not path.is_file():
        raise MissingInputError(f"{path}: missing; run `teachers evaluate --out {eval_dir}` "
                                "first")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputFormatError(f"{path}: not JSON ({err})") from err
    if not isinstance(data, dict) or not isinstance(data.get("rows"), dict) or not data["rows"]:
        raise InputFormatError(f"{path}: expected an object with a non-empty 'rows' table")
    return dict(data)


def row_roles(evaluation: dict[str, Any], student: Path | None) -> dict[str, str]:
    """Role of every evaluation row, in order: baselines, members, the student, teachers.

    The baselines are the trivial forecasters of ``teachers evaluate --baseline``.

    ``teachers evaluate`` names a checkpoint's row after its run directory (the student's:
    ``student``'s directory) and a target set's row ``ensemble (<dir>)``; a row renamed with
    ``--name`` is a teacher row where the unmatched rows are as many as the target sets, a
    member otherwise.
    """
    rows = [name for name in evaluation["rows"] if name not in BASELINE_ROWS]
    checkpoints = [Path(p) for p in evaluation.get("checkpoints", [])]
    targets = list(evaluation.get("targets", []))
    ordered: dict[str, str] = {name: "baseline" for name in evaluation["rows"]
                               if name in BASELINE_ROWS}
    for path in checkpoints:
        name = path.parent.name if path.name == "best.pt" else path.stem
        if name in evaluation["rows"] and name not in ordered:
            is_student = student is not None and path.parent.resolve() == student.resolve()
            ordered[name] = "student" if is_student else "member"
    unmatched = [name for name in rows if name not in ordered]
    for name in unmatched:
        # evaluate's own name for a target set's row, or as many rows left as target sets
        is_teacher = name.startswith("ensemble (") or len(unmatched) == len(targets)
        ordered[name] = "teachers" if is_teacher and targets else "member"
    order = {"baseline": 0, "member": 1, "student": 2, "teachers": 3}
    return dict(sorted(ordered.items(), key=lambda item: order[item[1]]))


def run_dirs(paths: list[Path]) -> list[Path]:
    """Training run directories: each path itself, or (an ensemble) its member runs.

    Raises:
        MissingInputError: A path holds neither ``metrics.csv`` nor runs that have one.
    """
    out: list[Path] = []
    for path in paths:
        if (path / "metrics.csv").is_file():
            out.append(path)
            continue
        members = sorted(p.parent for p in path.glob("*/metrics.csv"))
        if not members:
            raise MissingInputError(f"{path}: no metrics.csv, nor run directories holding one "
                                    "(give a `teachers train` run or an ensemble directory)")
        out.extend(members)
    return out


def read_curves(run_dir: Path, role: str) -> RunCurves:
    """The training curves of one run.

    Raises:
        MissingInputError: No ``metrics.csv``.
        InputFormatError: No ``epoch`` column, or a value that is not a number.
    """
    path = run_dir / "metrics.csv"
    if not path.is_file():
        raise MissingInputError(f"{path}: missing (not a finished `teachers train` run)")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows or "epoch" not in rows[0]:
        raise InputFormatError(f"{path}: expected a header with 'epoch' and one row per epoch")
    try:
        epochs = tuple(int(r["epoch"]) for r in rows)
        columns = {key: tuple(float(r[key]) if r.get(key) not in (None, "") else float("nan")
                              for r in rows)
                   for key in rows[0] if key != "epoch"}
    except ValueError as err:
        raise InputFormatError(f"{path}: {err}") from err
    return RunCurves(run_dir.name, role, epochs, columns)


def _future_steps(shard: Path) -> int:
    meta = pq.read_schema(shard).metadata or {}
    raw = meta.get(b"teachers.future_steps")
    if raw is None:
        raise InputFormatError(f"{shard}: no teachers.future_steps metadata (not a prediction "
                               "shard)")
    return int(raw)


def member_outputs(pred_dir: Path, store: FeatureStore) -> list[ModelOutputs]:
    """Every member's predictions of ``store``'s scenarios, re-expressed in its frames.

    Raises:
        MissingInputError: ``pred_dir`` holds no member directory.
        PredictionShardError: A member did not predict one of the scenarios, or predicts
            another horizon than the store's.
    """
    from teachers.data.formats.predictions_arrow import read_prediction_shard
    from teachers.data.formats.shards import shard_paths

    member_dirs = sorted(p for p in pred_dir.iterdir() if p.is_dir()) if pred_dir.is_dir() \
        else []
    for member_dir in member_dirs:
        check_utf8_path(member_dir, "member folder")
    if not member_dirs:
        raise MissingInputError(f"{pred_dir}: no member prediction directories "
                                "(PRED/<member>/shard-*.parquet)")
    position = {sid: i for i, sid in enumerate(store.scenario_ids)}
    steps = store.arrays["future_xy_m"].shape[1]
    out = []
    for member_dir in member_dirs:
        found: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}
        member_id = member_dir.name
        for shard in shard_paths(member_dir):
            horizon = _future_steps(shard)
            if horizon != steps:
                raise PredictionShardError(f"{shard}: predicts T={horizon} steps, the report's "
                                           f"features have T={steps}")
            pred = read_prediction_shard(shard, horizon)
            member_id = pred.member_id or member_id
            for row, sid in enumerate(pred.scenario_ids):
                if sid in position:
                    found[position[sid]] = (pred.pred_xy_m[row], pred.probs[row],
                                            pred.origin_xy_m[row], float(pred.rotation_rad[row]))
        missing = [sid for sid, i in position.items() if i not in found]
        if missing:
            raise PredictionShardError(f"{member_dir}: no prediction for {len(missing)} of the "
                                       f"report's scenarios, e.g. {missing[0]} (predict the "
                                       "same shard set the evaluation used)")
        xy = np.empty((len(position), *found[0][0].shape), np.float64)
        probs = np.empty((len(position), found[0][1].shape[0]), np.float64)
        for i, (traj, p, origin, rotation) in found.items():
            # A member with another history length has another frame: go through the source.
            source = to_source(traj.astype(np.float64), origin, rotation)
            xy[i] = to_frame(source, store.arrays["origin_xy_m"][i],
                             float(store.arrays["rotation_rad"][i]))
            probs[i] = p
        out.append(ModelOutputs(member_id, "member", xy, probs, np.ones(probs.shape, bool)))
    return out


def teacher_outputs(targets: Path, store: FeatureStore, name: str = "teachers") -> ModelOutputs:
    """The teacher targets of ``store``'s scenarios as a model (padded slots invalid)."""
    from teachers.data.formats.targets_arrow import load_targets, num_targets_of

    steps = store.arrays["future_xy_m"].shape[1]
    loaded = load_targets(targets, store.scenario_ids, steps, num_targets_of(targets))
    mask = loaded.teacher_mask
    conf = np.where(mask, loaded.teacher_conf.astype(np.float64), 0.0)
    return ModelOutputs(name, "teachers", loaded.teacher_xy_m.astype(np.float64),
                        conf / conf.sum(axis=1, keepdims=True), mask)


def features_without_student(scenarios: list[Scenario], predictions: Path | None,
                             targets: Path | None) -> FeatureConfig:
    """The features of a report without a student: the defaults, fitted to the inputs.

    The history is cut to what every scenario holds and the horizon is the one the members
    predicted (else the targets', else the defaults cut to the scenarios), so a WOMD run
    (11 history steps, 80 to predict) gets a report too; inputs the defaults already fit keep
    exactly the defaults.
    """
    from teachers.data.formats.shards import read_manifest, shard_paths

    base = FeatureConfig()
    history = min([base.history_steps, *(sc.history_steps for sc in scenarios)])
    future = min([base.future_steps, *(sc.future_steps for sc in scenarios)])
    member_dirs = sorted(p for p in predictions.iterdir() if p.is_dir()) \
        if predictions is not None and predictions.is_dir() else []
    for member_dir in member_dirs:
        check_utf8_path(member_dir, "member folder")
    shards = shard_paths(member_dirs[0]) if member_dirs else []
    if shards:
        future = _future_steps(shards[0])
    elif targets is not None:
        recorded = ((read_manifest(targets) or {}).get("config") or {}).get("future_steps")
        future = int(recorded) if isinstance(recorded, int) and recorded > 0 else future
    return FeatureConfig(**{**base.to_dict(), "history_steps": history,
                            "future_steps": future})


def load_student(run_dir: Path, device: str = "cpu") -> tuple[Any, FeatureConfig]:
    """The student model of a run directory (its ``best.pt``) and its feature config.

    Raises:
        MissingInputError: No ``best.pt``.
    """
    from teachers.train.checkpoint import model_from_checkpoint

    path = run_dir / "best.pt"
    if not path.is_file():
        raise MissingInputError(f"{path}: missing (not a finished `teachers train` run)")
    model, cfg = model_from_checkpoint(path, device)
    return model, cfg.features


def student_outputs(model: Any, store: FeatureStore, name: str,
                    device: str = "cpu") -> ModelOutputs:
    """The student's predictions of ``store``'s scenarios."""
    from teachers.models.inference import predict_store

    pred, probs = predict_store(model, store, device=device)
    return ModelOutputs(name, "student", pred.astype(np.float64), probs.astype(np.float64),
                        np.ones(probs.shape, bool))


def load_inputs(eval_dir: Path, shards: Path, runs: list[Path], student: Path | None,
                predictions: Path | None, targets: Path | None,
                device: str = "cpu") -> ReportInputs:
    """Read every input of a report.

    Args:
        eval_dir: ``teachers evaluate`` output directory (``metrics.json``).
        shards: The scenario shard set it evaluated.
        runs: Member run directories or ensemble directories (training curves).
        student: The student's run directory (curves, and its predictions), or None.
        predictions: Members' prediction shards of ``shards``, or None.
        targets: Teacher targets of ``shards``, or None.
        device: Where the student runs.

    Raises:
        MissingInputError: A file the report needs is absent.
        InputFormatError: The shard set is not the one evaluated (another scenario count).
    """
    from teachers.data.formats.shards import load_scenarios

    evaluation = read_evaluation(eval_dir)
    scenarios = load_scenarios(shards)
    expected = evaluation.get("num_scenarios")
    if expected is not None and int(expected) != len(scenarios):
        raise InputFormatError(f"{shards}: {len(scenarios)} scenarios, but "
                               f"{eval_dir / 'metrics.json'} evaluated {expected}; give the "
                               "shard set the evaluation ran on")
    curves = [read_curves(r, "member") for r in run_dirs(runs)]
    model, features = (load_student(student, device) if student is not None
                       else (None, features_without_student(scenarios, predictions, targets)))
    if student is not None:
        curves.append(read_curves(student, "student"))
    store = build_feature_store(scenarios, features, total=len(scenarios))
    roles = row_roles(evaluation, student)
    models: list[ModelOutputs] = []
    if predictions is not None:
        models.extend(member_outputs(predictions, store))
    if targets is not None:
        name = next((n for n, role in roles.items() if role == "teachers"), "teachers")
        models.append(teacher_outputs(targets, store, name))
    if model is not None and student is not None:
        name = next((n for n, role in roles.items() if role == "student"), student.name)
        models.append(student_outputs(model, store, name, device))
    return ReportInputs(shards.name, shards, scenarios, store, evaluation, roles,
                        tuple(curves), tuple(models))
