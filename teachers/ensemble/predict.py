"""Members' predictions on a scenario shard set, written as prediction shards.

For every member of an ensemble directory (see :mod:`teachers.ensemble.members`) and every
scenario shard ``shard-NNNNN.parquet`` of a shard set, in manifest order, the member's best
checkpoint predicts the reference window (K trajectories and their softmax probabilities, in
the focal agent frame, with the frame's origin and rotation) and the result is written to
``PRED/<member_id>/shard-NNNNN.parquet`` (:func:`~teachers.ensemble.predictions.
write_prediction_shard`), so shard ``NNNNN`` of every member holds the same scenarios in the
same order. Each member directory gets a ``manifest.json`` keyed by what made it: kind
``predictions``, the member id, batch size, device and format version as config, and the
checkpoint's sha256 plus the scenario shards' sha256 as inputs. A re-run keeps the shards
already written (prediction is deterministic: same checkpoint and shards give the same bytes)
and refuses a directory made from another checkpoint or shard set unless ``overwrite``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from teachers.data.dataset import build_feature_store
from teachers.data.schema import Scenario, table_to_scenarios
from teachers.data.shards import (
    MANIFEST_NAME,
    PARTIAL_NAME,
    ShardSetSpec,
    atomic_write_json,
    file_sha256,
    prepare_output,
    read_manifest,
    read_shard_table,
    shard_paths,
)
from teachers.ensemble.members import is_finished, member_error, read_ensemble
from teachers.ensemble.predictions import (
    PREDICTIONS_VERSION,
    MemberPredictions,
    write_prediction_shard,
)
from teachers.errors import (
    CheckpointError,
    ConfigError,
    InputFormatError,
    StaleShardsError,
    TeachersError,
)
from teachers.models.misc import MISCModel
from teachers.parallel import ParallelConfig, run_parallel
from teachers.train.config import TrainConfig, train_config_from_dict


@dataclass(frozen=True)
class PredictJob:
    """One member's prediction job.

    Attributes:
        member_id: The member.
        checkpoint: Its best checkpoint.
        scenarios: The scenario shard set directory (with a manifest).
        out_dir: ``PRED/<member_id>``.
        batch_size: Scenarios per forward pass.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        num_threads: torch intra-op threads of the job.
        overwrite: Replace a prediction set made from another checkpoint or shard set.
    """

    member_id: str
    checkpoint: Path
    scenarios: Path
    out_dir: Path
    batch_size: int = 64
    device: str = "cpu"
    num_threads: int = 1
    overwrite: bool = False


@dataclass(frozen=True)
class PredictSummary:
    """What one prediction job reports back.

    Attributes:
        member_id: The member.
        shards_written: Prediction shards written by this job.
        shards_kept: Prediction shards already there from an earlier run (same spec).
        num_scenarios: Scenarios predicted in the whole set.
        seconds: Wall time of the job.
    """

    member_id: str
    shards_written: int
    shards_kept: int
    num_scenarios: int
    seconds: float


def prediction_spec(member_id: str, checkpoint_sha256: str, scenario_manifest: dict[str, Any],
                    batch_size: int, device: str) -> ShardSetSpec:
    """The identity of a member's prediction set.

    ``device`` is part of it because CUDA and CPU kernels give different bytes, and
    ``batch_size`` because batches are padded to their largest scenario.
    """
    inputs = {"checkpoint": checkpoint_sha256}
    inputs.update({f"scenarios/{s['name']}": s["sha256"] for s in scenario_manifest["shards"]})
    return ShardSetSpec("predictions", {"member_id": member_id, "batch_size": batch_size,
                                        "device": device,
                                        "predictions_version": PREDICTIONS_VERSION},
                        inputs, int(scenario_manifest["shard_size"]))


def predict_scenarios(model: MISCModel, config: TrainConfig, scenarios: Sequence[Scenario],
                      member_id: str, batch_size: int = 64,
                      device: torch.device | str = "cpu") -> MemberPredictions:
    """A member's predictions of the reference window of ``scenarios``, in their order.

    Returns:
        ``pred_xy_m [S, K, T, 2]`` in each scenario's focal agent frame, softmax ``probs
        [S, K]``, and the frames' origins and rotations.
    """
    from teachers.evaluate import predict_store

    store = build_feature_store(scenarios, config.features, total=len(scenarios))
    if not len(store):
        k, t = config.model.num_modes, config.model.future_steps
        return MemberPredictions(member_id, [], np.zeros((0, k, t, 2), np.float32),
                                 np.zeros((0, k), np.float32), np.zeros((0, 2)), np.zeros(0))
    pred_xy, probs = predict_store(model, store, batch_size=batch_size, device=device,
                                   window="ref")
    return MemberPredictions(member_id, list(store.scenario_ids), pred_xy, probs,
                             store.arrays["origin_xy_m"].astype(np.float64),
                             store.arrays["rotation_rad"].astype(np.float64))


def scenario_manifest(shards: Path) -> dict[str, Any]:
    """The manifest of a scenario shard set directory, checked to list existing shards.

    Raises:
        InputFormatError: Not a finished shard set directory (a single file has no manifest).
    """
    if not shards.is_dir():
        raise InputFormatError(f"{shards}: predict needs a scenario shard set directory with a "
                               f"{MANIFEST_NAME}, not a single file")
    shard_paths(shards)  # raises on a missing manifest, another schema version, missing files
    manifest = read_manifest(shards)
    assert manifest is not None
    return manifest


def predict_member(job: PredictJob) -> PredictSummary:
    """Write (or complete) one member's prediction set: one parallel job.

    Raises:
        StaleShardsError: ``job.out_dir`` holds predictions of another checkpoint or shard set
            (without ``overwrite``), or a scenario shard changed since its manifest.
        CheckpointError: Unreadable checkpoint.
        TeachersError: Any other of the package's errors; each names the member.
    """
    try:
        return _predict_member(job)
    except TeachersError as err:
        raise member_error(err, job.member_id) from err


def _predict_member(job: PredictJob) -> PredictSummary:
    started = time.perf_counter()
    manifest = scenario_manifest(job.scenarios)
    spec = prediction_spec(job.member_id, file_sha256(job.checkpoint), manifest,
                           job.batch_size, job.device)
    done = prepare_output(job.out_dir, spec, job.overwrite)
    if done and all((job.out_dir / s["name"]).exists() for s in manifest["shards"]):
        return PredictSummary(job.member_id, 0, len(manifest["shards"]),
                              int(manifest["num_rows"]), time.perf_counter() - started)
    atomic_write_json(job.out_dir / PARTIAL_NAME, spec.header())

    from teachers.train.loop import model_from_checkpoint

    saved_threads = torch.get_num_threads()
    torch.set_num_threads(job.num_threads)
    entries, written, kept = [], 0, 0
    try:
        model, config = model_from_checkpoint(job.checkpoint, job.device)
        for shard in manifest["shards"]:
            out_path = job.out_dir / shard["name"]
            if out_path.exists():
                kept += 1
            else:
                source = job.scenarios / shard["name"]
                if file_sha256(source) != shard["sha256"]:
                    raise StaleShardsError(f"{source}: content differs from the sha256 in "
                                           f"{job.scenarios / MANIFEST_NAME}; rebuild the "
                                           "scenario shard set")
                scenarios = table_to_scenarios(read_shard_table(source), where=str(source))
                write_prediction_shard(out_path, predict_scenarios(
                    model, config, scenarios, job.member_id, job.batch_size, job.device))
                written += 1
            entries.append({"name": shard["name"], "num_scenarios": int(shard["num_rows"]),
                            "num_rows": int(shard["num_rows"]) * config.model.num_modes,
                            "sha256": file_sha256(out_path)})
    finally:
        torch.set_num_threads(saved_threads)
    out_manifest = {**spec.header(), "shards": entries,
                    "num_scenarios": sum(e["num_scenarios"] for e in entries),
                    "num_rows": sum(e["num_rows"] for e in entries),
                    "member_id": job.member_id, "num_modes": config.model.num_modes,
                    "future_steps": config.model.future_steps,
                    "predictions_version": PREDICTIONS_VERSION}
    atomic_write_json(job.out_dir / MANIFEST_NAME, out_manifest)
    (job.out_dir / PARTIAL_NAME).unlink(missing_ok=True)
    return PredictSummary(job.member_id, written, kept, out_manifest["num_scenarios"],
                          time.perf_counter() - started)


def predict_ensemble(ens_dir: Path, shards: Path, out_dir: Path,
                     members: Sequence[str] | None = None, batch_size: int = 64,
                     device: str = "cpu", num_threads: int = 1, overwrite: bool = False,
                     parallel: ParallelConfig | None = None) -> list[PredictSummary]:
    """Write every (selected) member's prediction set under ``out_dir``, members in parallel.

    Args:
        ens_dir: Ensemble directory with ``ensemble.json`` and finished members.
        shards: Scenario shard set directory.
        out_dir: ``PRED``; member ``m`` goes to ``PRED/m``.
        members: Member ids to predict with (default: all of ``ensemble.json``).
        batch_size: Scenarios per forward pass.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        num_threads: torch intra-op threads per job.
        overwrite: Replace prediction sets made from another checkpoint or shard set.
        parallel: Where the member jobs run (default: loky, one job at a time).

    Returns:
        One summary per member, in member-id order.

    Raises:
        ConfigError: No ensemble there, or an unknown member id.
        CheckpointError: A member is not finished training.
        StaleShardsError: An existing prediction set of another spec (without ``overwrite``).
    """
    ens_dir, shards = ens_dir.expanduser().resolve(), shards.expanduser().resolve()
    out_dir = out_dir.expanduser().resolve()
    entries = {e["member_id"]: e for e in read_ensemble(ens_dir)}
    if not entries:
        raise ConfigError(f"{ens_dir}: no ensemble.json listing members; run "
                          "`teachers ensemble-train --out` there first")
    chosen = sorted(entries) if not members else sorted(dict.fromkeys(members))
    unknown = [m for m in chosen if m not in entries]
    if unknown:
        raise ConfigError(f"{ens_dir}: no member(s) {unknown}; it holds {sorted(entries)}")
    scenario_manifest(shards)  # fail once here rather than once per member job
    jobs = []
    for mid in chosen:
        cfg = train_config_from_dict(entries[mid]["config"])
        if not is_finished(ens_dir / mid, cfg):
            raise CheckpointError(f"{ens_dir / mid}: member {mid} has not finished training "
                                  "(re-run ensemble-train to resume it)")
        jobs.append((PredictJob(mid, ens_dir / mid / "best.pt", shards, out_dir / mid,
                                batch_size, device, num_threads, overwrite),))
    return run_parallel(predict_member, jobs, parallel or ParallelConfig(),
                        description="members predicted")
