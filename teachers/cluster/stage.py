"""The cluster stage: every member's prediction shards in, teacher-target shards out.

Input (see :mod:`teachers.data.formats.predictions_arrow`)::

    PRED/<member_id>/manifest.json          one finished prediction shard set per member
    PRED/<member_id>/shard-NNNNN.parquet    shard NNNNN of every member: the same scenarios

Output (see :mod:`teachers.data.formats.targets_arrow`)::

    TARGETS/shard-NNNNN.parquet             J targets per scenario of prediction shard NNNNN
    TARGETS/manifest.json                   kind "targets": config (J, method and its
                                            parameters: seed, restarts, ... for kmeans,
                                            nms_threshold_m and nms_fill for nms; T,
                                            targets version, ...), inputs = sha256 of every
                                            member's manifest; sample_rate_hz and
                                            member_modes (member id -> K) beside them

For every shard index the members' shards are read and validated
(:func:`~teachers.data.formats.predictions_arrow.read_prediction_shard`: NaN, negative scores,
scores not summing to 1, duplicate rows and schema drift raise its named errors), stacked, and each
trajectory gets the weight ``score / number of members that predicted the scenario``, so a
scenario's weights sum to 1. Members may predict different numbers of modes (other
backbones, imported submissions, see :mod:`teachers.data.tools.import_predictions`): their modes
are pooled side by side, and for members of equal K the result is what it always was. They
must agree on T, on each scenario's focal frame (which the targets record, so they can be
moved to the world frame) and on the sample rate where their manifests record one.
The scenarios are clustered ``chunk_size`` at a time (bounded memory) by
:func:`~teachers.cluster.kmeans.weighted_kmeans` or
:func:`~teachers.cluster.aggregate.endpoint_nms`, and the targets written atomically.

Missing members: a member directory without a finished manifest, a member without shard
NNNNN, or a member shard without some of the shard's scenarios is a
:class:`~teachers.errors.PredictionShardError` (or the shard-set reader's
:class:`~teachers.errors.InputFormatError`); with ``allow_missing_members`` the stage logs a
warning and clusters the members present (their weights renormalised as above).

A scenario with fewer distinct trajectories than ``J`` gets fewer targets (the rest of its
slots are empty, see :mod:`teachers.cluster.kmeans`); the count is logged and kept in the
manifest. A target set of another ``J`` than the trainer wants is the trainer's business: a
J above the student's K is refused when training starts, a smaller one leaves slots empty.

Resumable: a shard already under its final name (same spec) is kept, since its bytes are
what a fresh run writes; shards missing from a finished set are rebuilt. A directory holding
a set made from other inputs or another config is refused unless ``overwrite``.

Shards are independent jobs for :func:`~teachers.parallel.run_parallel` (loky, Dask, Ray);
each job reads its inputs and writes its output itself, so with a remote Dask cluster
``PRED`` and ``TARGETS`` must be on a filesystem the workers see under the same paths.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from teachers.cluster.aggregate import endpoint_nms
from teachers.cluster.config import ClusterConfig, Method, Weighting
from teachers.cluster.kmeans import ClusterResult, weighted_kmeans
from teachers.data.formats.paths import check_utf8_path, refuse_overlap
from teachers.data.formats.predictions import EnsembleChunk, stack_members
from teachers.data.formats.predictions_arrow import read_prediction_shard
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    ShardSetWriter,
    file_sha256,
    read_manifest,
    read_shard_table,
    shard_paths,
)
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import TARGETS_VERSION, write_targets
from teachers.errors import (
    EmptyInputError,
    InputFormatError,
    PredictionShardError,
    SchemaError,
)
from teachers.parallel import Backend, ParallelConfig, run_parallel

__all__ = ["ClusterConfig", "ClusterSummary", "Method", "cluster_chunk", "cluster_targets",
           "read_cluster_inputs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClusterSummary:
    """What a run of the cluster stage produced.

    Attributes:
        out_dir: The target shard set.
        members: Member ids found (sorted).
        num_shards: Target shards in the set.
        num_written: Shards written by this run (the others were already there).
        num_scenarios: Scenarios with targets.
        num_short: Scenarios with fewer than ``J`` targets.
        manifest: The manifest written.
    """

    out_dir: Path
    members: tuple[str, ...]
    num_shards: int
    num_written: int
    num_scenarios: int
    num_short: int
    manifest: dict[str, Any]


@dataclass(frozen=True)
class _ShardJob:
    """One output shard: its members' input shards and where it goes."""

    name: str
    inputs: tuple[tuple[str, Path], ...]
    out_path: Path
    future_steps: int
    config: ClusterConfig
    sample_rate_hz: float | None = None


def cluster_chunk(traj_xy_m: np.ndarray, weights: np.ndarray, config: ClusterConfig
                  ) -> ClusterResult:
    """Targets of ``[S, P, T, 2]`` trajectories with ``[S, P]`` weights by ``config.method``."""
    if config.method is Method.NMS:
        return endpoint_nms(traj_xy_m, weights, config.num_targets,
                            threshold_m=config.nms_threshold_m, fill=config.nms_fill)
    return weighted_kmeans(traj_xy_m, weights, config.num_targets, restarts=config.restarts,
                           max_iter=config.max_iter, tol=config.tol, seed=config.seed)


def _where(job: _ShardJob) -> str:
    """The output shard and its inputs, for messages."""
    return f"{job.out_path.name} from {', '.join(str(p) for _, p in job.inputs)}"


def _shard_inputs(job: _ShardJob) -> tuple[list[str], np.ndarray, np.ndarray]:
    """One shard's stacked members.

    Returns:
        Its ``S`` scenario ids, ``[S, P, T, 2]`` trajectories (metres, agent frame; ``P`` the
        members' modes pooled, ``N*K`` for equal K) and ``[S, P]`` weights (scores / members
        present).
    """
    chunk = _stacked(job)
    traj, weights = _pooled(chunk, job.config.weighting)
    return list(chunk.scenario_ids), traj, weights


def _pooled(chunk: EnsembleChunk, weighting: Weighting = Weighting.SCORES
            ) -> tuple[np.ndarray, np.ndarray]:
    """``[S, P, T, 2]`` trajectories and ``[S, P]`` weights (scores / members present).

    With ``weighting`` uniform, a member's weight ``1 / members present`` is split equally over
    its ``K_n`` modes instead of by its scores.
    """
    traj, probs = chunk.pooled()
    present = chunk.present.sum(axis=1)
    if weighting is Weighting.UNIFORM:
        share = chunk.mode_present / chunk.mode_present.sum(axis=1, keepdims=True)  # [N, K]
        uniform = chunk.present[:, :, None] * share[None]  # [S, N, K]
        probs = uniform.reshape(len(uniform), -1)[:, chunk.mode_present.reshape(-1)]
    return traj, probs.astype(np.float64) / np.maximum(present, 1)[:, None]


def _stacked(job: _ShardJob) -> EnsembleChunk:
    """One shard's members, read, checked and stacked."""
    where = _where(job)
    preds = []
    for member_id, path in job.inputs:
        pred = read_prediction_shard(path, job.future_steps)
        if pred.scenario_ids and pred.member_id != member_id:
            raise PredictionShardError(f"{path}: holds member {pred.member_id!r}, expected "
                                       f"{member_id!r} (its directory)")
        preds.append(pred)
    chunk = stack_members(preds, allow_missing=job.config.allow_missing_members, where=where)
    if not chunk.present.all():
        log.warning("%s: %d of %d scenarios lack some members; clustering the members present",
                    job.out_path.name, int((~chunk.present.all(axis=1)).sum()),
                    len(chunk.scenario_ids))
    return chunk


def read_cluster_inputs(pred_dir: Path, allow_missing_members: bool = False
                        ) -> Iterator[tuple[list[str], np.ndarray, np.ndarray]]:
    """What the stage clusters, shard by shard, for benchmarks and checks.

    Yields:
        Per shard: its ``S`` scenario ids, trajectories ``[S, N*K, T, 2]`` (metres, agent frame)
        and weights ``[S, N*K]`` (each member's scores divided by the members present).

    Raises:
        The errors of :func:`cluster_targets` for bad or inconsistent prediction shards.
    """
    members, _ = _members(pred_dir, allow_missing_members)
    future_steps = _future_steps(next(iter(members.values()))[0])
    config = ClusterConfig(allow_missing_members=allow_missing_members)
    for job in _jobs(pred_dir, pred_dir, members, future_steps, config):
        yield _shard_inputs(job)


def _cluster_shard(job: _ShardJob) -> dict[str, Any]:
    """Read, stack, weight, cluster and write one shard; returns its row counts."""
    chunk = _stacked(job)
    scenario_ids = list(chunk.scenario_ids)
    traj, weights = _pooled(chunk, job.config.weighting)
    s, _, t, _ = traj.shape
    j = job.config.num_targets
    xy = np.zeros((s, j, t, 2), np.float32)
    conf = np.zeros((s, j), np.float32)
    mask = np.zeros((s, j), bool)
    for start in range(0, s, job.config.chunk_size):
        part = slice(start, start + job.config.chunk_size)
        result = cluster_chunk(traj[part], weights[part], job.config)
        xy[part], conf[part], mask[part] = result.centroids_xy_m, result.conf, result.mask
    if s and not mask[:, 0].all():
        bad = scenario_ids[int(np.flatnonzero(~mask[:, 0])[0])]
        raise PredictionShardError(f"{_where(job)}: scenario {bad} got no target (no "
                                   "trajectory with positive weight)")
    try:
        targets = TeacherTargets(scenario_ids, xy, conf, mask, chunk.origin_xy_m,
                                 chunk.rotation_rad)
    except PredictionShardError as err:
        raise PredictionShardError(f"{_where(job)}: {err}") from err
    write_targets(job.out_path, targets, job.sample_rate_hz, chunk.member_modes)
    return {"name": job.name, "num_rows": int(mask.sum()), "num_scenarios": s,
            "num_short": int((mask.sum(axis=1) < j).sum())}


def _future_steps(path: Path) -> int:
    """``T`` of a prediction shard, from the width of its ``trajectory_xy`` column."""
    try:
        field = pq.read_schema(path).field("trajectory_xy")
    except KeyError as err:
        raise SchemaError(f"{path}: missing column 'trajectory_xy'") from err
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: not a readable Parquet file ({err})") from err
    if not pa.types.is_fixed_size_list(field.type) or field.type.list_size % 2:
        raise SchemaError(f"{path}: column 'trajectory_xy' has type {field.type}, expected "
                          "fixed_size_list<float32>[2T]")
    return int(field.type.list_size // 2)


def _members(pred_dir: Path, allow_missing: bool
             ) -> tuple[dict[str, list[Path]], dict[str, dict[str, Any]]]:
    """Member id -> its prediction shard paths, and -> its manifest, for every finished set."""
    if not pred_dir.is_dir():
        raise InputFormatError(f"{pred_dir}: no such predictions directory")
    if (pred_dir / MANIFEST_NAME).exists():
        raise InputFormatError(f"{pred_dir}: holds one shard set; pass the directory that "
                               "holds one folder per member (PRED/<member_id>/)")
    members: dict[str, list[Path]] = {}
    manifests: dict[str, dict[str, Any]] = {}
    for member_dir in sorted(p for p in pred_dir.iterdir()
                             if p.is_dir() and not p.name.startswith(".")):
        check_utf8_path(member_dir, "member folder")
        manifest = read_manifest(member_dir)
        if manifest is None and allow_missing:
            log.warning("%s: no %s (unfinished member); skipping it", member_dir, MANIFEST_NAME)
            continue
        paths = shard_paths(member_dir)
        assert manifest is not None
        if manifest.get("kind", "predictions") != "predictions":
            raise InputFormatError(f"{member_dir / MANIFEST_NAME}: a {manifest.get('kind')} "
                                   "shard set, expected predictions")
        members[member_dir.name], manifests[member_dir.name] = paths, manifest
    if not members:
        raise EmptyInputError(f"{pred_dir}: no member prediction sets "
                              "(PRED/<member_id>/manifest.json)")
    return members, manifests


def _sample_rate(pred_dir: Path, manifests: dict[str, dict[str, Any]]) -> float | None:
    """The members' common sample rate, where their manifests record one (else None).

    Raises:
        PredictionShardError: Members record different rates.
    """
    rates = {m: float(v) for m, man in manifests.items()
             if (v := man.get("sample_rate_hz")) is not None}
    if len(set(rates.values())) > 1:
        raise PredictionShardError(f"{pred_dir}: members predict at different sample rates "
                                   f"{dict(sorted(rates.items()))} Hz, expected one rate")
    return next(iter(rates.values())) if rates else None


def _jobs(pred_dir: Path, out_dir: Path, members: dict[str, list[Path]], future_steps: int,
          config: ClusterConfig, sample_rate_hz: float | None = None) -> list[_ShardJob]:
    """One job per shard name, with the members that have that shard."""
    by_name: dict[str, dict[str, Path]] = {}
    for member_id, paths in members.items():
        for path in paths:
            by_name.setdefault(path.name, {})[member_id] = path
    jobs = []
    for name in sorted(by_name):
        have = by_name[name]
        missing = sorted(set(members) - set(have))
        if missing and not config.allow_missing_members:
            raise PredictionShardError(f"{pred_dir}: members {missing} have no {name} (members "
                                       f"{sorted(have)} do); pass --allow-missing-members to "
                                       "cluster the members present")
        if missing:
            log.warning("%s: members %s have no %s; clustering the %d present", pred_dir,
                        missing, name, len(have))
        jobs.append(_ShardJob(name, tuple(sorted(have.items())), out_dir / name,
                              future_steps, config, sample_rate_hz))
    return jobs


def cluster_targets(pred_dir: Path, out_dir: Path, config: ClusterConfig,
                    parallel: ParallelConfig | None = None, overwrite: bool = False,
                    ) -> ClusterSummary:
    """Run the cluster stage: teacher-target shards from every member's prediction shards.

    Args:
        pred_dir: ``PRED``, one sub-directory (a prediction shard set) per member.
        out_dir: ``TARGETS``, the target shard set to write.
        config: Method and parameters.
        parallel: Where shard jobs run (default: serially, with a progress bar).
        overwrite: Replace a target set made from other inputs or another config.

    Returns:
        Counts and the manifest.

    Raises:
        EmptyInputError: No member sets under ``pred_dir``.
        InputFormatError: A member set is unfinished or unreadable (without
            ``allow_missing_members``).
        PredictionShardError: Missing members or scenarios (without
            ``allow_missing_members``), NaN trajectories, bad scores or duplicate rows.
        SchemaError: Schema drift (another version, horizon or column types).
        StaleShardsError: ``out_dir`` holds another set and ``overwrite`` is False.
        OutputPathError: ``out_dir`` is, lies inside or holds ``pred_dir``.
    """
    refuse_overlap(out_dir, {"predictions directory": pred_dir}, "output directory")
    parallel = parallel or ParallelConfig(backend=Backend.SERIAL)
    members, manifests = _members(pred_dir, config.allow_missing_members)
    first = [paths[0] for paths in members.values() if paths]
    future_steps = _future_steps(first[0]) if first else 0
    sample_rate_hz = _sample_rate(pred_dir, manifests)
    jobs = _jobs(pred_dir, out_dir, members, future_steps, config, sample_rate_hz)
    # Target shards mirror prediction shards, so the set's shard size is theirs.
    sizes = {m.get("shard_size") for m in manifests.values()}
    spec = ShardSetSpec(
        kind="targets", config={**config.to_dict(), "future_steps": future_steps,
                                "targets_version": TARGETS_VERSION},
        inputs={m: file_sha256(pred_dir / m / MANIFEST_NAME) for m in members},
        shard_size=int(sizes.pop() or 0) if len(sizes) == 1 else 0)
    writer = ShardSetWriter(out_dir, spec, overwrite)
    finished = writer.prepare()
    if finished is not None:
        return _summary(out_dir, members, finished, written=0)
    todo = set(writer.missing(job.out_path.name for job in jobs))
    done = run_parallel(_cluster_shard, [(job,) for job in jobs if job.name in todo], parallel,
                        description="cluster")
    counts = {entry["name"]: entry for entry in done}
    entries = [counts.get(job.name) or _shard_counts(job.out_path, config.num_targets)
               for job in jobs]
    manifest = writer.finish(entries,
                             num_scenarios=sum(e["num_scenarios"] for e in entries),
                             num_short=sum(e["num_short"] for e in entries),
                             members=sorted(members), sample_rate_hz=sample_rate_hz,
                             member_modes=_member_modes(manifests),
                             targets_version=TARGETS_VERSION)
    summary = _summary(out_dir, members, manifest, written=len(done))
    if summary.num_short:
        log.warning("%s: %d of %d scenarios have fewer than J=%d distinct trajectories and so "
                    "fewer targets", out_dir, summary.num_short, summary.num_scenarios,
                    config.num_targets)
    return summary


def _member_modes(manifests: dict[str, dict[str, Any]]) -> dict[str, int | None]:
    """Member id -> K as its manifest records it (``num_modes``; None where it does not)."""
    return {m: (int(v) if isinstance(v := man.get("num_modes"), int) else None)
            for m, man in sorted(manifests.items())}


def _shard_counts(path: Path, num_targets: int) -> dict[str, Any]:
    """Row counts of a target shard written by an earlier run."""
    ids = read_shard_table(path, columns=["scenario_id"]).column("scenario_id").to_numpy(
        zero_copy_only=False)
    _, per_scenario = np.unique(ids, return_counts=True)
    return {"name": path.name, "num_rows": len(ids), "num_scenarios": len(per_scenario),
            "num_short": int((per_scenario < num_targets).sum())}


def _summary(out_dir: Path, members: Iterable[str], manifest: dict[str, Any],
             written: int) -> ClusterSummary:
    return ClusterSummary(out_dir=out_dir, members=tuple(sorted(members)),
                          num_shards=len(manifest.get("shards", [])), num_written=written,
                          num_scenarios=int(manifest.get("num_scenarios", 0)),
                          num_short=int(manifest.get("num_short", 0)), manifest=manifest)
