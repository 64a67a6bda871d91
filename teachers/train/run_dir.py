"""A training run's directory: its files, what it was trained on, and where it resumes.

A run directory (``teachers train --out``, one per ensemble member) holds::

    config.json              the TrainConfig (a resumed run must match it)
    inputs.json              the digest of each input shard set it trained on
    checkpoints/epoch-NNN.pt one per finished epoch (model, optimiser, history, best score)
    best.pt                  the epoch with the lowest validation ``select_metric`` (of the
                             epochs from ``select_from_fraction`` of the schedule on)
    metrics.csv              one row per finished epoch, rewritten atomically from the history
                             (deterministic: same seed, same bytes)
    timing.csv               wall time and throughput per epoch (appended; varies run to run)
    train.log                an ensemble member's training output (appended; varies)

The epoch checkpoint is the last file an epoch writes: it marks the epoch finished, so that a
killed run resumes after the last epoch whose checkpoint exists (:func:`resume_point`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from teachers.data.formats.shards import (
    atomic_write_bytes,
    atomic_write_json,
    naming_file,
    set_digest,
)
from teachers.errors import CheckpointError
from teachers.progress import package_log_handlers
from teachers.train.config import TrainConfig

CONFIG_NAME = "config.json"
"""The run's :class:`~teachers.train.config.TrainConfig` as plain data."""
INPUTS_NAME = "inputs.json"
"""A run's record of what it was trained on: the sha256 of each input (see :func:`run_inputs`)."""
BEST_NAME = "best.pt"
"""The checkpoint of the epoch with the best validation score."""
METRICS_NAME = "metrics.csv"
"""One row of metrics per finished epoch."""
TIMING_NAME = "timing.csv"
"""Wall time and throughput per epoch (not deterministic)."""
CHECKPOINTS_DIR = "checkpoints"
"""The folder of the per-epoch checkpoints."""
LOG_NAME = "train.log"
"""An ensemble member's training output (appended on every run, see :func:`run_logs`)."""

INPUT_KEYS = ("train", "val", "targets")
"""The keys of ``TrainConfig.data`` that name input shard sets (recorded in ``inputs.json``)."""

_EPOCH_RE = re.compile(r"epoch-(\d{3,})\.pt$")


def epoch_checkpoint(run_dir: Path, epoch: int) -> Path:
    """The checkpoint of (0-based) ``epoch`` in ``run_dir``: ``checkpoints/epoch-NNN.pt``."""
    return run_dir / CHECKPOINTS_DIR / f"epoch-{epoch:03d}.pt"


def epoch_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """Finished epoch checkpoints of a run, in epoch order: ``(epoch, path)`` each."""
    found = []
    for path in (run_dir / CHECKPOINTS_DIR).glob("epoch-*.pt"):
        match = _EPOCH_RE.search(path.name)
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def write_metrics_csv(path: Path, history: list[dict[str, Any]]) -> None:
    """Write the per-epoch metric rows (union of their keys, sorted after ``epoch``)."""
    keys = sorted({k for row in history for k in row} - {"epoch"})
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=["epoch", *keys], lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_bytes(path, buffer.getvalue().encode())


def append_timing(path: Path, row: dict[str, Any]) -> None:
    """Append one row of per-epoch timings (header on first write)."""
    new = not path.exists()
    with open(path, "a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(row), lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def clear_run(run_dir: Path) -> None:
    """Delete a run's epoch checkpoints, ``best.pt``, metrics and timing (its config stays)."""
    for _, path in epoch_checkpoints(run_dir):
        path.unlink()
    for name in (BEST_NAME, METRICS_NAME, TIMING_NAME):
        (run_dir / name).unlink(missing_ok=True)


def run_inputs(cfg: TrainConfig) -> dict[str, str | None]:
    """The digest of each of ``cfg.data``'s train, val and targets sets (``inputs.json``)."""
    return {key: set_digest(getattr(cfg.data, key)) for key in INPUT_KEYS}


def changed_inputs(run_dir: Path, cfg: TrainConfig) -> list[str]:
    """Which of ``cfg``'s inputs (train, val, targets) differ from those ``run_dir`` trained on.

    A run without checkpoints has trained on nothing: no input has changed. A run records its
    inputs in ``inputs.json``; one trained before that record existed is judged by time: an
    input whose manifest is newer than the run's first epoch checkpoint was remade after the
    run started, so it counts as changed.
    """
    finished = epoch_checkpoints(run_dir)
    if not finished and not (run_dir / BEST_NAME).exists():
        return []
    path = run_dir / INPUTS_NAME
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            return list(INPUT_KEYS)
        new = run_inputs(cfg)
        return [key for key in INPUT_KEYS if old.get(key) != new[key]]
    if not finished:
        return list(INPUT_KEYS)
    started = finished[0][1].stat().st_mtime
    return [key for key in INPUT_KEYS
            if (file := naming_file(getattr(cfg.data, key))) is not None
            and file.stat().st_mtime > started]


def run_config_matches(run_dir: Path, cfg: TrainConfig) -> bool:
    """Whether ``run_dir`` holds a run of exactly ``cfg`` on exactly ``cfg``'s inputs.

    ``run_dir/config.json`` must equal ``cfg`` in every field, defaults included: a field
    added to :class:`TrainConfig` since the run was trained makes it another config. And no
    input may have changed since (:func:`changed_inputs`): teacher targets or shards remade
    at the same path make its results stale, not reused.
    """
    path = run_dir / CONFIG_NAME
    if not path.is_file():
        return False
    try:
        same = bool(json.loads(path.read_text()) == cfg.to_dict())
    except json.JSONDecodeError:
        return False
    return same and not changed_inputs(run_dir, cfg)


def is_finished(run_dir: Path, config: TrainConfig) -> bool:
    """Whether a run of exactly ``config`` has ``best.pt`` and the checkpoint of its last epoch.

    A run directory that holds another config (a field changed or added since) is not
    finished: its checkpoints answer another question.
    """
    finished = epoch_checkpoints(run_dir)
    return (run_dir / BEST_NAME).is_file() and bool(finished) and \
        finished[-1][0] >= config.optim.epochs - 1 and run_config_matches(run_dir, config)


def check_run_dir(run_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> None:
    """Refuse a run directory that holds another run (unless ``overwrite``) or checkpoints.

    Another run is one of another config, or of the same config on inputs changed since it
    trained (:func:`changed_inputs`); ``overwrite`` clears it so that it trains anew. Call
    :func:`record_run` once the directory is accepted (:func:`open_run` does both).

    Raises:
        CheckpointError: Another run without ``overwrite``, or checkpoints without
            ``resume``.
    """
    config_path = run_dir / CONFIG_NAME
    if config_path.exists():
        other_config = json.loads(config_path.read_text()) != cfg.to_dict()
        changed = changed_inputs(run_dir, cfg)
        if other_config or changed:
            if not overwrite:
                what = "another config" if other_config else (
                    "the same config on inputs remade since it trained ("
                    + ", ".join(f"{key} {getattr(cfg.data, key)}" for key in changed) + ")")
                raise CheckpointError(f"{run_dir}: holds a run with {what}; pass "
                                      "--overwrite to replace it or choose another --out")
            clear_run(run_dir)
            (run_dir / INPUTS_NAME).unlink(missing_ok=True)
            return
        if not resume and epoch_checkpoints(run_dir):
            raise CheckpointError(f"{run_dir}: already holds checkpoints; pass --resume to "
                                  "continue the run")


def record_run(run_dir: Path, cfg: TrainConfig) -> None:
    """Write ``run_dir``'s ``config.json`` and ``inputs.json`` (atomically) before training."""
    atomic_write_json(run_dir / CONFIG_NAME, cfg.to_dict())
    atomic_write_json(run_dir / INPUTS_NAME, run_inputs(cfg))


def open_run(run_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> None:
    """Accept ``run_dir`` for a run of ``cfg`` (:func:`check_run_dir`) and record it there.

    Raises:
        CheckpointError: See :func:`check_run_dir`.
    """
    check_run_dir(run_dir, cfg, resume, overwrite)
    record_run(run_dir, cfg)


def resume_point(run_dirs: Sequence[Path]) -> tuple[int, list[Path | None]]:
    """The first epoch to train and, per run, the checkpoint to resume from.

    Runs trained together go on from the last epoch that every one of them finished; for a
    single run that is its last epoch checkpoint.

    Returns:
        ``(start_epoch, paths)``: ``paths[i]`` is run ``i``'s checkpoint of epoch
        ``start_epoch - 1`` (None when ``start_epoch`` is 0).

    Raises:
        CheckpointError: A run lacks the checkpoint of the epoch the others resume from.
    """
    finished = [dict(epoch_checkpoints(d)) for d in run_dirs]
    start = min((max(f) + 1 if f else 0) for f in finished)
    paths: list[Path | None] = []
    for run_dir, done in zip(run_dirs, finished, strict=True):
        if start and start - 1 not in done:
            raise CheckpointError(f"{run_dir}: no checkpoint of epoch {start - 1}, which the "
                                  "other members of its batch resume from")
        paths.append(done[start - 1] if start else None)
    return start, paths


def best_checkpoint(run_dir: Path) -> Path:
    """A trained run's best checkpoint: ``best.pt``, or its last epoch's without one.

    Raises:
        CheckpointError: The run holds neither.
    """
    best = run_dir / BEST_NAME
    if best.exists():
        return best
    finished = epoch_checkpoints(run_dir)
    if not finished:
        raise CheckpointError(f"{run_dir}: training finished without a checkpoint")
    return finished[-1][1]


@contextlib.contextmanager
def run_logs(logs: Mapping[str, Path], capture_output: bool = False) -> Iterator[None]:
    """Send the package's log records about each run (or about all) into its log file.

    A run is named by its directory's name (an ensemble member's id). A record tagged
    ``extra={"member": NAME}`` goes to run ``NAME``'s file only, an untagged one whose message
    starts with ``NAME:`` (as :func:`~teachers.train.engine.record_epoch` writes them) too;
    any other record goes to every file. Files are appended to, progress bars are off.

    Args:
        logs: Run name -> its log file (``RUN/train.log``, :data:`LOG_NAME`).
        capture_output: Also send stdout and stderr into the file (of one run only).
    """
    if capture_output and len(logs) != 1:
        raise ValueError(f"capture_output needs one run's log, got {len(logs)}")
    ids = set(logs)
    handlers: list[logging.Handler] = []
    with contextlib.ExitStack() as stack:
        for member, path in logs.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            stream = stack.enter_context(path.open("a", buffering=1))
            handler = logging.StreamHandler(stream)

            def keep(record: logging.LogRecord, member: str = member) -> bool:
                tagged = getattr(record, "member", None)
                if tagged is not None:
                    return bool(tagged == member)
                prefix = record.getMessage().split(":", 1)[0]
                return prefix == member or prefix not in ids

            handler.addFilter(keep)
            handlers.append(handler)
        stack.enter_context(package_log_handlers(handlers))
        if capture_output:
            stack.enter_context(contextlib.redirect_stdout(stream))
            stack.enter_context(contextlib.redirect_stderr(stream))
        yield
