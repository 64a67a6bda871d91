"""Ensemble members: N MISC models trained without teacher targets, differing by seed and lr.

The paper (Teacher-Target Generation) ensembles models "launched with different seeds of random
number generators, optimized with different learning rates, etc." of MISC *without*
Teacher-Target Constraints; its experiments use 10 of them. Members come from a grid (the
product of seeds and learning rates, seeds outer) or from an explicit list of per-member
override dicts, each applied over one base config. An ensemble directory holds::

    ENS/
      ensemble.json               every member ever recorded here: id, overrides, full config
      m00-seed0-lr1e-03/          one ``teachers train`` run directory per member:
        config.json               config.json, checkpoints/epoch-NNN.pt, best.pt, metrics.csv
        train.log                 and the member's training output (appended on every run)
      m01-seed0-lr5e-04/

Re-running is cheap and safe: a finished member (``best.pt`` plus the checkpoint of its last
epoch) is skipped, an interrupted one resumes from its last finished epoch (CPU training is
bit-identical, so the result is the same as an uninterrupted run), and a member id that exists
with another config is refused rather than silently mixed.

Members that share an architecture (everything but seed, learning rate and schedule, weight
decay, clipping and augmentation: :data:`teachers.ensemble.batched.PER_MEMBER_KEYS`) train by
default in one process as one batched model (:mod:`teachers.ensemble.batched`) with one feature
store, on the serial and loky backends; the run directories are the same as a separate run's.
Other members, ``batched=False`` (``--separate``) and the Dask and Ray backends run one job
per member through :func:`teachers.parallel.run_parallel`; each job trains one member with
``torch.set_num_threads(num_threads or 1)``, a batched job with the threads of the member jobs
it replaces.
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import logging
import math
import os
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from teachers import __version__
from teachers.config import apply_overrides, differing_keys, load_config_file, set_dotted
from teachers.data.formats.shards import atomic_write_json, config_hash, make_output_dir
from teachers.errors import ConfigError, StaleShardsError, TeachersError
from teachers.metrics.names import MIN_FDE_6
from teachers.parallel import Backend, ParallelConfig, run_parallel
from teachers.train.config import TrainConfig, train_config_from_dict
from teachers.train.run_dir import (
    CONFIG_NAME,
    INPUTS_NAME,
    LOG_NAME,
    METRICS_NAME,
    changed_inputs,
    clear_run,
    epoch_checkpoints,
    is_finished,
    run_logs,
)

logger = logging.getLogger(__name__)

ENSEMBLE_FILE = "ensemble.json"
ENSEMBLE_VERSION = 1
#: Config keys whose relative paths are made absolute (jobs may run in another directory).
_PATH_KEYS = ("train", "val", "targets")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class MemberSpec:
    """One ensemble member.

    Attributes:
        member_id: Readable, deterministic id, e.g. ``m00-seed0-lr1e-03``; its run directory.
        overrides: Dotted key -> value: what this member changes in the base config.
        config: The member's full training config.
    """

    member_id: str
    overrides: dict[str, Any]
    config: TrainConfig


@dataclass(frozen=True)
class MemberSummary:
    """What one member job reports back (small, so cheap to return from a worker).

    Attributes:
        member_id: The member.
        status: ``trained`` (from scratch), ``resumed`` (from an interrupted run) or
            ``skipped`` (already finished).
        epochs: Epochs finished.
        best_val_min_fde_6: Lowest validation minFDE6 over its epochs, metres (NaN without
            validation).
        seconds: Wall time of this job (0 when skipped).
    """

    member_id: str
    status: str
    epochs: int
    best_val_min_fde_6: float
    seconds: float


def format_lr(lr: float) -> str:
    """A learning rate as a short, exact token for member ids: ``1e-03``, ``2.5e-04``."""
    mantissa, exponent = f"{lr:.12e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{exponent}"


def member_id(index: int, config: TrainConfig, name: str = "", width: int = 2) -> str:
    """The id of member ``index``: ``m{index}-seed{seed}-lr{lr}`` plus ``-{name}`` if given."""
    ident = f"m{index:0{width}d}-seed{config.seed}-lr{format_lr(config.optim.lr)}"
    return f"{ident}-{name}" if name else ident


def load_base_values(config_path: Path | None, overrides: Sequence[str],
                     fields: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The base config as a nested dict: a config file (or defaults) plus overrides.

    ``overrides`` are ``key=value`` strings (``--set``), ``fields`` typed option values
    (``key -> value``) applied last, as given.

    Relative data paths are made absolute, so that members running on other workers (another
    working directory) read the same shard sets.

    Raises:
        ConfigError: Unreadable file, malformed override or an invalid base config.
    """
    try:
        values = _absolute_data_paths(apply_overrides(
            load_config_file(config_path) if config_path else {}, list(overrides), fields))
        train_config_from_dict(values)  # fail early on a bad base, before naming any member
    except ConfigError as err:
        if config_path is None or str(err).startswith(str(config_path)):
            raise
        where = (f"{config_path} (plus command-line overrides)" if overrides or fields
                 else str(config_path))
        raise ConfigError(f"{where}: {err}") from err
    return values


def _absolute_data_paths(values: dict[str, Any]) -> dict[str, Any]:
    data = values.get("data")
    if isinstance(data, dict):
        for key in _PATH_KEYS:
            if isinstance(data.get(key), str) and data[key]:
                data[key] = str(Path(data[key]).expanduser().resolve())
    return values


def flatten_overrides(entry: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested and/or dotted override mappings as one flat ``{"a.b": value}`` dict."""
    flat: dict[str, Any] = {}
    for key, value in entry.items():
        if not isinstance(key, str) or not key:
            raise ConfigError(f"member override key {key!r}: expected a non-empty string")
        dotted = prefix + key
        if isinstance(value, Mapping):
            flat.update(flatten_overrides(value, dotted + "."))
        else:
            flat[dotted] = value
    return flat


def member_config(base_values: Mapping[str, Any], overrides: Mapping[str, Any]) -> TrainConfig:
    """The base config with a member's dotted overrides applied (data paths made absolute).

    Raises:
        ConfigError: Unknown key, wrong type or invalid value.
    """
    values = copy.deepcopy(dict(base_values))
    for key, value in overrides.items():
        set_dotted(values, key, value, f"member override {key!r}")
    return train_config_from_dict(_absolute_data_paths(values))


def _check_members(members: list[MemberSpec]) -> list[MemberSpec]:
    ids = [m.member_id for m in members]
    for mid in ids:
        if ids.count(mid) > 1:
            raise ConfigError(f"member id {mid} occurs twice; give list entries distinct names")
    seen: dict[str, str] = {}
    for m in members:
        if m.config.loss.teacher:
            raise ConfigError(f"member {m.member_id}: loss.teacher is on; ensemble members "
                              "train without teacher targets (paper, Teacher-Target Generation)")
        key = config_hash(m.config.to_dict())
        if key in seen:
            raise ConfigError(f"members {seen[key]} and {m.member_id} have the same config and "
                              "would train identical models; vary seed, lr or another key")
        seen[key] = m.member_id
    return members


def grid_members(base_values: Mapping[str, Any], seeds: Sequence[int] | None = None,
                 lrs: Sequence[float] | None = None, count: int | None = None,
                 ) -> list[MemberSpec]:
    """Members from the seed x learning-rate grid (seeds outer), the first ``count`` of it.

    Args:
        base_values: The base config as a nested dict (see :func:`load_base_values`).
        seeds: Seeds; ``None`` means the base seed, or ``count`` consecutive seeds from it
            when ``count`` is given.
        lrs: Peak learning rates; ``None`` means the base ``optim.lr``.
        count: Number of members (``None``: the whole grid).

    Raises:
        ConfigError: ``count`` larger than the grid, an empty list or an invalid value.
    """
    base = train_config_from_dict(copy.deepcopy(dict(base_values)))
    if seeds is None:
        seeds = [base.seed + i for i in range(count)] if count else [base.seed]
    if lrs is None:
        lrs = [base.optim.lr]
    if not seeds or not lrs:
        raise ConfigError("the member grid needs at least one seed and one learning rate")
    grid = list(itertools.product(seeds, lrs))
    if count is not None and not 1 <= count <= len(grid):
        raise ConfigError(f"--members {count}: the grid of {len(seeds)} seeds x {len(lrs)} "
                          f"learning rates has {len(grid)} members")
    grid = grid[:count] if count else grid
    width = max(2, len(str(len(grid) - 1)))
    members = []
    for index, (seed, lr) in enumerate(grid):
        overrides = {"seed": int(seed), "optim.lr": float(lr)}
        cfg = member_config(base_values, overrides)
        members.append(MemberSpec(member_id(index, cfg, width=width), overrides, cfg))
    return _check_members(members)


class _ListLoader(yaml.SafeLoader):
    """SafeLoader that reads ``1e-3`` as a float (YAML 1.2), as learning rates are written."""


_ListLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def load_member_list(path: Path) -> list[dict[str, Any]]:
    """Read a YAML list of per-member override dicts.

    Each entry maps config keys (nested sections or dotted keys) to values, plus an optional
    ``name`` appended to the member id::

        - {seed: 0, optim.lr: 1e-3}
        - seed: 1
          optim: {lr: 5e-4}
          model: {backbone: vectornet}
          name: vectornet

    Raises:
        ConfigError: Unreadable file, not a non-empty list of mappings.
    """
    try:
        entries = yaml.load(path.read_text(), Loader=_ListLoader)
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read the member list ({err})") from err
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: expected a non-empty YAML list of member override dicts, "
                          f"got {type(entries).__name__}")
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}: entry {i} is {type(entry).__name__}, expected a mapping")
    return [dict(e) for e in entries]


def list_members(base_values: Mapping[str, Any], entries: Sequence[Mapping[str, Any]],
                 count: int | None = None, where: str = "member list") -> list[MemberSpec]:
    """Members from explicit override dicts (the first ``count`` of them).

    Args:
        base_values: The base config as a nested dict.
        entries: One override mapping per member (see :func:`load_member_list`).
        count: Number of members (``None``: all entries).
        where: Name of the list, for messages.

    Raises:
        ConfigError: An invalid entry or name, duplicate ids or identical configs.
    """
    if count is not None and not 1 <= count <= len(entries):
        raise ConfigError(f"--members {count}: {where} has {len(entries)} entries")
    entries = list(entries)[:count] if count else list(entries)
    width = max(2, len(str(len(entries) - 1)))
    members = []
    for index, entry in enumerate(entries):
        entry = dict(entry)
        name = entry.pop("name", "")
        if name and (not isinstance(name, str) or not _NAME_RE.match(name)):
            raise ConfigError(f"{where}: entry {index} name {name!r}: use letters, digits, "
                              "'_', '.' and '-'")
        overrides = flatten_overrides(entry)
        try:
            cfg = member_config(base_values, overrides)
        except ConfigError as err:
            raise ConfigError(f"{where}: entry {index}: {err}") from err
        members.append(MemberSpec(member_id(index, cfg, name, width), overrides, cfg))
    return _check_members(members)


def _metrics_summary(run_dir: Path) -> tuple[int, float]:
    path = run_dir / METRICS_NAME
    if not path.exists():
        return 0, math.nan
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    key = f"val_{MIN_FDE_6}"
    values = [float(r[key]) for r in rows if r.get(key)]
    return len(rows), min(values) if values else math.nan


def member_error(err: TeachersError, member_id: str) -> TeachersError:
    """The same named error with the member id in front of its message (raise it ``from err``)."""
    return type(err)(f"member {member_id}: {err}")


def train_member(spec: MemberSpec, ens_dir: Path, device: str | None = None) -> MemberSummary:
    """Train (or resume, or skip) one member in ``ens_dir / spec.member_id``: one parallel job.

    Args:
        spec: The member.
        ens_dir: The ensemble directory (absolute when jobs run on other workers).
        device: Where it trains (e.g. its GPU of :func:`job_devices`); None: its config's.

    Returns:
        The member's summary.

    Raises:
        TeachersError: The trainer's own error type, with the member id in the message.
    """
    from teachers.train.loop import train

    run_dir = ens_dir / spec.member_id
    if is_finished(run_dir, spec.config):
        epochs, best = _metrics_summary(run_dir)
        return MemberSummary(spec.member_id, "skipped", epochs, best, 0.0)
    done = epoch_checkpoints(run_dir)
    status = "resumed" if done else "trained"
    saved_threads = torch.get_num_threads()
    torch.set_num_threads(spec.config.num_threads or 1)
    started = time.perf_counter()
    try:
        with run_logs({spec.member_id: run_dir / LOG_NAME}, capture_output=True):
            logger.info("member %s: %s in %s (from epoch %d of %d), config hash %s",
                     spec.member_id, "resuming" if done else "training", run_dir,
                     done[-1][0] + 1 if done else 0, spec.config.optim.epochs,
                     config_hash(spec.config.to_dict())[:12])
            try:
                result = train(spec.config, run_dir, resume=True, device=device)
            except BaseException:
                logger.exception("member %s failed", spec.member_id)
                raise
            logger.info("member %s: finished in %.1f s, best checkpoint %s", spec.member_id,
                     time.perf_counter() - started, result.best_checkpoint)
    except TeachersError as err:
        raise member_error(err, spec.member_id) from err
    except Exception as err:
        err.add_note(f"while training ensemble member {spec.member_id} in {run_dir}")
        raise
    finally:
        torch.set_num_threads(saved_threads)
    epochs, best = _metrics_summary(run_dir)
    return MemberSummary(spec.member_id, status, epochs, best, time.perf_counter() - started)


def read_ensemble(ens_dir: Path) -> list[dict[str, Any]]:
    """The member entries of ``ens_dir/ensemble.json`` (empty where there is none).

    Each entry holds ``member_id``, ``overrides``, ``config`` (full) and ``config_hash``.

    Raises:
        ConfigError: The file is not valid JSON or of another version.
    """
    path = ens_dir / ENSEMBLE_FILE
    if not path.exists():
        return []
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON ({err})") from err
    if data.get("ensemble_version") != ENSEMBLE_VERSION:
        raise ConfigError(f"{path}: ensemble version {data.get('ensemble_version')!r}, "
                          f"expected {ENSEMBLE_VERSION}")
    return list(data["members"])


def record_members(ens_dir: Path, members: Sequence[MemberSpec],
                   overwrite: bool = False) -> list[dict[str, Any]]:
    """Add ``members`` to ``ens_dir/ensemble.json`` (atomically); return all its entries.

    Members recorded by earlier runs stay listed; a member id that is already recorded, or
    whose run directory holds a run, with another config is refused, or with ``overwrite``
    its run is deleted (checkpoints, metrics, config, evaluation) so that it trains anew.

    Raises:
        StaleShardsError: A member id exists with another config (without ``overwrite``).
    """
    entries = {e["member_id"]: e for e in read_ensemble(ens_dir)}
    for m in members:
        new = m.config.to_dict()
        old = entries.get(m.member_id, {}).get("config")
        config_path = ens_dir / m.member_id / CONFIG_NAME
        if old is None and config_path.exists():
            old = json.loads(config_path.read_text())
        remade = changed_inputs(ens_dir / m.member_id, m.config) \
            if overwrite and old == new and config_path.exists() else []
        if old is not None and (old != new or remade) and overwrite:
            logger.warning("member %s: %s holds %s; retraining it", m.member_id,
                           ens_dir / m.member_id,
                           f"a run on inputs remade since ({', '.join(remade)})" if remade
                           else "another config (differs in "
                           f"{', '.join(differing_keys(old, new)[:6])})")
            clear_run(ens_dir / m.member_id)
            for name in (CONFIG_NAME, "result.json", INPUTS_NAME):
                (ens_dir / m.member_id / name).unlink(missing_ok=True)
        elif old is not None and old != new:
            raise StaleShardsError(
                f"{ens_dir / m.member_id}: member {m.member_id} was trained with another config "
                f"(differs in {', '.join(differing_keys(old, new)[:6])}); choose another --out or "
                "delete that member's directory")
        entries[m.member_id] = {"member_id": m.member_id, "overrides": m.overrides,
                                "config": new, "config_hash": config_hash(new)}
    ordered = [entries[k] for k in sorted(entries)]
    atomic_write_json(ens_dir / ENSEMBLE_FILE, {"ensemble_version": ENSEMBLE_VERSION,
                                                "package_version": __version__,
                                                "members": ordered})
    return ordered


def train_member_group(specs: Sequence[MemberSpec], ens_dir: Path, threads: int = 1,
                       batch_alone: bool = False,
                       device: str | None = None) -> list[MemberSummary]:
    """Train members as one batched model (one member: :func:`train_member`): one parallel job.

    Args:
        specs: Members that share everything but :data:`~teachers.ensemble.batched.
            PER_MEMBER_KEYS` (see :func:`~teachers.ensemble.batched.batch_groups`).
        ens_dir: The ensemble directory.
        threads: torch threads of the batched job.
        batch_alone: A lone member whose run was trained batched goes on batched (see
            :mod:`teachers.ensemble.batched`) rather than through :func:`train_member`.
        device: Where the job trains (:func:`job_devices`); None: the configs' ``device``.

    Returns:
        One summary per member, in the order of ``specs``.
    """
    from teachers.ensemble.batched import resumes_batched, train_batched

    if len(specs) == 1 and not (batch_alone and resumes_batched(ens_dir / specs[0].member_id)):
        return [train_member(specs[0], ens_dir, device)]
    done = train_batched([s.member_id for s in specs], [s.config for s in specs], ens_dir,
                         threads, device=device)
    summaries = []
    for spec, (status, seconds) in zip(specs, done, strict=True):
        epochs, best = _metrics_summary(ens_dir / spec.member_id)
        summaries.append(MemberSummary(spec.member_id, status, epochs, best, seconds))
    return summaries


def plan_jobs(members: Sequence[MemberSpec], parallel: ParallelConfig, batched: bool = True,
              ens_dir: Path | None = None) -> list[tuple[list[MemberSpec], int, bool]]:
    """The jobs that train ``members``: ``(members of the job, torch threads, batched)`` each.

    With ``batched`` on the serial or loky backend, members that can train as one batched
    model (:func:`~teachers.ensemble.batched.batch_groups`) form one job, or one per
    concurrent loky job (contiguous, near-equal parts of at least two members) so that the
    cores the member jobs would have used train; otherwise every member is a job of its own.
    Every job runs with ``num_threads or 1`` threads, as a member job does, so results do not
    depend on how many threads a job got. ``batched`` in a job's tuple: a lone member whose
    run was trained batched goes on batched. A run in ``ens_dir`` that was started as a
    separate job goes on as one.
    """
    from teachers.ensemble.batched import batch_groups, resumes_batched, unbatchable_reason

    def started_separately(spec: MemberSpec) -> bool:
        run_dir = ens_dir / spec.member_id if ens_dir else None
        return run_dir is not None and bool(epoch_checkpoints(run_dir)) and \
            not resumes_batched(run_dir)

    local = parallel.backend in (Backend.SERIAL, Backend.LOKY)
    together = [i for i, m in enumerate(members) if not started_separately(m)] \
        if batched and local else []
    groups = [[together[j] for j in g]
              for g in batch_groups([members[i].config for i in together])]
    groups += [[i] for i in range(len(members)) if i not in together]
    groups.sort(key=lambda g: g[0])
    slots = 1 if parallel.backend is Backend.SERIAL else \
        parallel.n_jobs if parallel.n_jobs > 0 else os.cpu_count() or 1
    jobs = []
    for group in groups:
        # Parts of two or more: a lone fresh member would train unbatched (other numbers).
        for part in np.array_split(np.asarray(group), max(1, min(slots, len(group) // 2))):
            specs = [members[int(i)] for i in part]
            jobs.append((specs, specs[0].config.num_threads or 1,
                         batched and local and not unbatchable_reason(specs[0].config)))
    return jobs


def job_devices(configured: Sequence[str], cuda_count: int | None = None) -> list[str | None]:
    """Where each member job trains: the jobs configured as plain ``cuda`` spread round robin.

    Args:
        configured: Each job's configured ``device`` (``cpu``, ``cuda`` or ``cuda:N``).
        cuda_count: Visible GPUs; None asks torch (tests pass it).

    Returns:
        Per job, ``cuda:i`` (``i`` counting the plain-``cuda`` jobs modulo the visible GPUs,
        :func:`~teachers.models.devices.member_devices`) or None: the config's own device.
        The device is not part of a member's config, so a run resumes on any GPU.
    """
    from teachers.models.devices import member_devices

    spread = [i for i, device in enumerate(configured) if device == "cuda"]
    out: list[str | None] = [None] * len(configured)
    if spread:
        for i, device in zip(spread, member_devices("cuda", len(spread), cuda_count),
                             strict=True):
            out[i] = device
    return out


def train_ensemble(members: Sequence[MemberSpec], ens_dir: Path,
                   parallel: ParallelConfig | None = None,
                   batched: bool = True, overwrite: bool = False) -> list[MemberSummary]:
    """Train every member not yet finished, in parallel; record them in ``ensemble.json``.

    Args:
        members: The members (see :func:`grid_members`, :func:`list_members`).
        ens_dir: The ensemble directory.
        parallel: Where the member jobs run (default: loky, one job at a time).
        batched: Train members that share an architecture as one batched model (see
            :func:`plan_jobs`); False trains every member as a job of its own.
        overwrite: Retrain a member whose run directory holds another config (its run is
            deleted first) instead of refusing it.

    Returns:
        One summary per member, in the order of ``members``.

    Raises:
        StaleShardsError: A member id exists in ``ens_dir`` with another config (without
            ``overwrite``).
        TeachersError: A member failed (its own error type, member id in the message).
    """
    members = _check_members(list(members))
    ens_dir = ens_dir.expanduser().resolve()
    make_output_dir(ens_dir)
    record_members(ens_dir, members, overwrite)
    summaries: dict[str, MemberSummary] = {}
    pending = []
    for m in members:
        if is_finished(ens_dir / m.member_id, m.config):
            epochs, best = _metrics_summary(ens_dir / m.member_id)
            summaries[m.member_id] = MemberSummary(m.member_id, "skipped", epochs, best, 0.0)
        else:
            pending.append(m)
    parallel = parallel or ParallelConfig()
    jobs = plan_jobs(pending, parallel, batched, ens_dir)
    devices = job_devices([specs[0].config.device for specs, _, _ in jobs])
    logger.info("%d members to train in %d jobs, %d already finished", len(pending), len(jobs),
                len(summaries))
    for done in run_parallel(train_member_group,
                             [(specs, ens_dir, threads, alone, device)
                              for (specs, threads, alone), device in zip(jobs, devices,
                                                                         strict=True)],
                             parallel, description="member jobs finished"):
        summaries.update((s.member_id, s) for s in done)
    return [summaries[m.member_id] for m in members]
