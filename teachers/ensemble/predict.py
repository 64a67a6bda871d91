"""Members' predictions on a scenario shard set, written as prediction shards.

For every member of an ensemble directory (see :mod:`teachers.ensemble.members`) and every
scenario shard ``shard-NNNNN.parquet`` of a shard set, in manifest order, the member's best
checkpoint predicts the reference window (K trajectories and their softmax probabilities, in
the focal agent frame, with the frame's origin and rotation) and the result is written to
``PRED/<member_id>/shard-NNNNN.parquet`` (:func:`~teachers.data.formats.predictions_arrow.
write_prediction_shard`), so shard ``NNNNN`` of every member holds the same scenarios in the
same order. Each member directory gets a ``manifest.json`` keyed by what made it: kind
``predictions``, the member id, batch size, device and format version as config, and the
checkpoint's sha256 plus the scenario shards' sha256 as inputs. A re-run keeps the shards
already written (prediction is deterministic: same checkpoint and shards give the same bytes)
and refuses a directory made from another checkpoint or shard set unless ``overwrite``.

The parallel jobs are scenario shards, not members: a job reads its shard and builds the
features once per distinct feature config, and every member lacking the shard predicts from
them (on 4 NGSIM members x 7,532 scenarios, 2 jobs: 61 s, was 144 s one job per member, same
bytes).

With ``batched=True`` the members of a job that share an architecture and feature config
predict in one vmapped forward per batch (:func:`~teachers.models.inference.
predict_store_batched`); their bytes then differ from the per-member default by float
rounding, so the manifest records ``batched``. ``device="cuda"`` spreads the members over the
visible GPUs round robin (:func:`~teachers.models.devices.member_devices`); ``amp`` runs them
under bfloat16 autocast (recorded in the manifest; on the CPU only where it is native, see
:mod:`teachers.models.devices`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import torch

from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import PREDICTIONS_VERSION, write_prediction_shard
from teachers.data.formats.scenario_arrow import table_to_scenarios
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    ShardSetWriter,
    file_sha256,
    read_manifest,
    read_shard_table,
    shard_paths,
    shard_size_of,
)
from teachers.data.view import store_cache
from teachers.data.view.dataset import FeatureStore, build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.ensemble.members import member_error, read_ensemble
from teachers.errors import (
    CheckpointError,
    ConfigError,
    InputFormatError,
    TeachersError,
)
from teachers.models.devices import check_amp, member_devices
from teachers.models.inference import predict_features, predict_store_batched
from teachers.models.misc import MISCModel
from teachers.parallel import Backend, ParallelConfig, run_parallel
from teachers.train.checkpoint import model_from_checkpoint
from teachers.train.config import TrainConfig, train_config_from_dict
from teachers.train.run_dir import is_finished


@dataclass(frozen=True)
class MemberTarget:
    """A member that still lacks a shard.

    Attributes:
        member_id: The member.
        checkpoint: Its best checkpoint.
        out_dir: ``PRED/<member_id>``.
    """

    member_id: str
    checkpoint: Path
    out_dir: Path
    device: str | None = None


@dataclass(frozen=True)
class PredictJob:
    """One scenario shard, predicted by the members that lack it: one parallel job.

    The shard is read once and its features built once per distinct feature config, then every
    member predicts from them (the features cost about as much as a member's forward passes).

    Attributes:
        shard: The shard's file name (``shard-NNNNN.parquet``).
        sha256: Its sha256 in the scenario manifest.
        scenarios: The scenario shard set directory (with a manifest).
        members: The members to predict with, in member-id order.
        batch_size: Scenarios per forward pass.
        device: ``cpu``, ``cuda`` or ``cuda:N``; a member's own ``device`` (its GPU of the
            round robin) wins.
        num_threads: torch intra-op threads of the job.
        batched: Members of one architecture and feature config predict in one vmapped
            forward per batch (on the device of the first of them).
        amp: bfloat16 autocast (CUDA, or a CPU with native bfloat16).
    """

    shard: str
    sha256: str
    scenarios: Path
    members: tuple[MemberTarget, ...]
    batch_size: int = 64
    device: str = "cpu"
    num_threads: int = 1
    batched: bool = False
    amp: bool = False


@dataclass(frozen=True)
class PredictSummary:
    """What prediction did for one member.

    Attributes:
        member_id: The member.
        shards_written: Prediction shards written by this run.
        shards_kept: Prediction shards already there from an earlier run (same spec).
        num_scenarios: Scenarios predicted in the whole set.
        seconds: Wall time of its forward passes (plus the features where it built them) and
            its share of reading the shards.
    """

    member_id: str
    shards_written: int
    shards_kept: int
    num_scenarios: int
    seconds: float


def prediction_spec(member_id: str, checkpoint_sha256: str, scenario_manifest: dict[str, Any],
                    batch_size: int, device: str, batched: bool = False,
                    amp: bool = False) -> ShardSetSpec:
    """The identity of a member's prediction set.

    ``device`` is part of it because CUDA and CPU kernels give different bytes, and
    ``batch_size`` because batches are padded to their largest scenario; ``batched`` and
    ``amp`` (recorded only when set, so default manifests keep their bytes) change rounding.
    """
    inputs = {"checkpoint": checkpoint_sha256}
    inputs.update({f"scenarios/{s['name']}": s["sha256"] for s in scenario_manifest["shards"]})
    config: dict[str, Any] = {"member_id": member_id, "batch_size": batch_size,
                              "device": device, "predictions_version": PREDICTIONS_VERSION}
    if batched:
        config["batched"] = True
    if amp:
        config["amp"] = True
    return ShardSetSpec("predictions", config, inputs,
                        shard_size_of(scenario_manifest, "the scenario shard set"))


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


def scenario_sample_rate_hz(shards: Path, manifest: dict[str, Any]) -> float | None:
    """The one sample rate of a scenario shard set, Hz; None for an empty or mixed-rate set.

    Prediction manifests record it, so that the cluster stage can record it in the targets.
    """
    rates: set[float] = set()
    for entry in manifest["shards"]:
        column = read_shard_table(shards / entry["name"], columns=["sample_rate_hz"]).column(0)
        rates.update(float(r) for r in pc.unique(column).to_pylist())
    return rates.pop() if len(rates) == 1 else None


def predict_shard(job: PredictJob) -> dict[str, float]:
    """Write ``job.shard`` of every member in ``job.members``; returns seconds per member.

    Raises:
        ShardIntegrityError: The scenario shard changed since its manifest.
        CheckpointError: Unreadable checkpoint.
        TeachersError: Any other of the package's errors; a member's own names the member.
    """
    source = job.scenarios / job.shard
    scenarios: list[Any] = []

    def shard_features(features: FeatureConfig) -> FeatureStore:
        """The shard's features: built here, or (store cache on) by an earlier command."""
        def build() -> FeatureStore:
            if not scenarios:
                # Verified against the sha256 the plan was keyed by, in the one read of the
                # shard (a cached store was built from content with that sha256).
                table = read_shard_table(source, sha256=job.sha256)
                scenarios.extend(table_to_scenarios(table, where=str(source)))
            return build_feature_store(scenarios, features, total=len(scenarios))

        return store_cache.cached(store_cache.shard_key(source, job.sha256, features), build)

    saved_threads = torch.get_num_threads()
    torch.set_num_threads(job.num_threads)
    stores: dict[FeatureConfig, FeatureStore] = {}
    seconds: dict[str, float] = {}
    try:
        loaded: dict[str, tuple[MISCModel, TrainConfig]] = {}
        for member in job.members:
            try:
                loaded[member.member_id] = model_from_checkpoint(member.checkpoint,
                                                                 member.device or job.device)
            except TeachersError as err:
                raise member_error(err, member.member_id) from err
        for group in _forward_groups(job, {m: cfg for m, (_, cfg) in loaded.items()}):
            begun = time.perf_counter()
            try:
                device = group[0].device or job.device
                features = loaded[group[0].member_id][1].features
                if features not in stores:  # the first member of a config pays
                    stores[features] = shard_features(features)
                results = _predict_group(job, group, [loaded[m.member_id][0] for m in group],
                                         features, stores[features], device)
                for member, result in zip(group, results, strict=True):
                    write_prediction_shard(member.out_dir / job.shard, result)
            except TeachersError as err:
                raise member_error(err, ", ".join(m.member_id for m in group)) from err
            for member in group:
                seconds[member.member_id] = (time.perf_counter() - begun) / len(group)
    finally:
        torch.set_num_threads(saved_threads)
    return seconds


def _forward_groups(job: PredictJob, configs: dict[str, TrainConfig],
                    ) -> list[tuple[MemberTarget, ...]]:
    """The job's members as they run: one at a time, or (``batched``) by architecture."""
    if not job.batched:
        return [(m,) for m in job.members]
    groups: dict[tuple[Any, ...], list[MemberTarget]] = {}
    for member in job.members:
        cfg = configs[member.member_id]
        groups.setdefault((cfg.model, cfg.features, member.device or job.device),
                          []).append(member)
    return [tuple(g) for g in groups.values()]


def _predict_group(job: PredictJob, group: tuple[MemberTarget, ...], models: list[MISCModel],
                   features: FeatureConfig, store: FeatureStore, device: str,
                   ) -> list[Predictions]:
    """Predictions of one member alone, or of a group in one vmapped forward per batch."""
    if len(group) == 1:
        return [predict_features(models[0], features, store, group[0].member_id,
                                 job.batch_size, device, amp=job.amp)]
    outputs = predict_store_batched(models, store, job.batch_size, device, amp=job.amp)
    frames = (store.arrays["origin_xy_m"].astype(np.float64),
              store.arrays["rotation_rad"].astype(np.float64)) if len(store) else \
        (np.zeros((0, 2)), np.zeros(0))
    return [Predictions(m.member_id, list(store.scenario_ids), pred_xy, probs, *frames)
            for m, (pred_xy, probs) in zip(group, outputs, strict=True)]


def _member_groups(members: list[MemberTarget], num_shards: int, parallel: ParallelConfig
                   ) -> list[tuple[MemberTarget, ...]]:
    """Members split into as many groups as it takes to keep ``n_jobs`` local jobs busy."""
    if not members:
        return []
    groups = 1
    if parallel.backend is Backend.LOKY and num_shards:
        jobs = parallel.n_jobs if parallel.n_jobs > 0 else os.cpu_count() or 1
        groups = max(1, min(len(members), -(-jobs // num_shards)))
    return [tuple(members[i::groups]) for i in range(groups)]


def predict_ensemble(ens_dir: Path, shards: Path, out_dir: Path,
                     members: Sequence[str] | None = None, batch_size: int = 64,
                     device: str = "cpu", num_threads: int = 1, overwrite: bool = False,
                     parallel: ParallelConfig | None = None, batched: bool = False,
                     amp: bool = False) -> list[PredictSummary]:
    """Write every (selected) member's prediction set under ``out_dir``, shards in parallel.

    Args:
        ens_dir: Ensemble directory with ``ensemble.json`` and finished members.
        shards: Scenario shard set directory.
        out_dir: ``PRED``; member ``m`` goes to ``PRED/m``.
        members: Member ids to predict with (default: all of ``ensemble.json``).
        batch_size: Scenarios per forward pass.
        device: ``cpu``, ``cuda`` (members round robin over the visible GPUs) or ``cuda:N``.
        num_threads: torch intra-op threads per job.
        overwrite: Replace prediction sets made from another checkpoint or shard set.
        parallel: Where the shard jobs run (default: loky, one job at a time): a job reads
            one scenario shard, builds its features once and predicts it with the members
            that lack it (members are split into groups when shards are fewer than jobs).
        batched: Members of one architecture predict in one vmapped forward per batch
            (faster; bytes differ from the default by float rounding).
        amp: bfloat16 autocast (CUDA, or a CPU with native bfloat16).

    Returns:
        One summary per member, in member-id order.

    Raises:
        ConfigError: No ensemble there, or an unknown member id.
        CheckpointError: A member is not finished training.
        StaleShardsError: An existing prediction set of another spec (without ``overwrite``).
        OutputPathError: ``out_dir`` is, lies inside or holds ``ens_dir`` or ``shards``.
    """
    check_amp(device, amp)
    ens_dir, shards = ens_dir.expanduser().resolve(), shards.expanduser().resolve()
    out_dir = out_dir.expanduser().resolve()
    refuse_overlap(out_dir, {"ensemble": ens_dir, "scenario shard set": shards},
                   "output directory")
    entries = {e["member_id"]: e for e in read_ensemble(ens_dir)}
    if not entries:
        raise ConfigError(f"{ens_dir}: no ensemble.json listing members; run "
                          "`teachers ensemble-train --out` there first")
    chosen = sorted(entries) if not members else sorted(dict.fromkeys(members))
    unknown = [m for m in chosen if m not in entries]
    if unknown:
        raise ConfigError(f"{ens_dir}: no member(s) {unknown}; it holds {sorted(entries)}")
    manifest = scenario_manifest(shards)
    parallel = parallel or ParallelConfig()
    writers: dict[str, tuple[MemberTarget, ShardSetWriter, TrainConfig]] = {}
    summaries: dict[str, PredictSummary] = {}
    names = [s["name"] for s in manifest["shards"]]
    # Round robin over the GPUs of device="cuda"; members of a batched group share the first's.
    placed = dict(zip(chosen, member_devices(device, len(chosen)), strict=True))
    for mid in chosen:
        cfg = train_config_from_dict(entries[mid]["config"])
        if not is_finished(ens_dir / mid, cfg):
            raise CheckpointError(f"{ens_dir / mid}: member {mid} has not finished training "
                                  "(re-run ensemble-train to resume it)")
        member = MemberTarget(mid, ens_dir / mid / "best.pt", out_dir / mid,
                              None if placed[mid] == device else placed[mid])
        try:
            spec = prediction_spec(mid, file_sha256(member.checkpoint), manifest, batch_size,
                                   device, batched, amp)
            writer = ShardSetWriter(member.out_dir, spec, overwrite)
            finished = writer.prepare()
        except TeachersError as err:
            raise member_error(err, mid) from err
        if finished is not None:
            summaries[mid] = PredictSummary(mid, 0, len(names), int(manifest["num_rows"]), 0.0)
            continue
        writers[mid] = (member, writer, cfg)
    todo = {name: [m for m, w, _ in writers.values() if w.missing([name])] for name in names}
    todo = {name: lacking for name, lacking in todo.items() if lacking}
    sha = {s["name"]: s["sha256"] for s in manifest["shards"]}
    jobs = [(PredictJob(name, sha[name], shards, group, batch_size, device, num_threads,
                        batched, amp),)
            for name, lacking in todo.items()
            for group in _member_groups(lacking, len(todo), parallel)]
    rate = scenario_sample_rate_hz(shards, manifest)
    seconds: dict[str, float] = {}
    written: dict[str, int] = {}
    for result in run_parallel(predict_shard, jobs, parallel, description="shards predicted"):
        for mid, spent in result.items():
            seconds[mid] = seconds.get(mid, 0.0) + spent
            written[mid] = written.get(mid, 0) + 1
    for mid, (_, writer, cfg) in writers.items():
        entries_out = [{"name": s["name"], "num_scenarios": int(s["num_rows"]),
                        "num_rows": int(s["num_rows"]) * cfg.model.num_modes}
                       for s in manifest["shards"]]
        out_manifest = writer.finish(
            entries_out, num_scenarios=sum(e["num_scenarios"] for e in entries_out),
            member_id=mid, num_modes=cfg.model.num_modes,
            future_steps=cfg.model.future_steps, predictions_version=PREDICTIONS_VERSION,
            sample_rate_hz=rate)
        done_now = written.get(mid, 0)
        summaries[mid] = PredictSummary(mid, done_now, len(names) - done_now,
                                        out_manifest["num_scenarios"], seconds.get(mid, 0.0))
    return [summaries[mid] for mid in chosen]
