"""Whole runs described in YAML: stages of ``teachers`` commands, skipped when up to date.

The file format (stages, vars, sweeps, dependencies) is in :mod:`teachers.pipeline.spec`.

Each stage runs ``python -m teachers <run...>`` in a subprocess (its output is shown and kept
in ``{workdir}/logs/<stage>.log``, written to a temporary file beside it and renamed over it
when the stage ends, so a symlink there is replaced, never written through); with ``jobs`` > 1,
up to that many stages whose dependencies are done run at once, each in one of ``jobs``
reusable worker processes (:mod:`teachers.pipeline.worker`; output in the log file only),
started in file order. After a stage succeeds, ``{workdir}/.pipeline/<stage>.json`` records
(atomically) the fingerprint of its command and inputs and of its outputs. A stage is skipped
when its command+inputs fingerprint and its outputs' fingerprint both match the record;
otherwise it runs again, and since every stage command is itself resumable (atomic shards,
``--resume`` for training), re-running after a crash finishes the work instead of starting
over. A failed stage stops new starts; the running ones finish (and are recorded) before the
error is raised.

The runner's own directories, ``logs/`` and ``.pipeline/``, must be directories of the
workdir itself: either one a symbolic link (or not a directory) is an
:class:`~teachers.errors.OutputPathError` before any stage starts, never written through.

Records: one this runner did not write (not valid JSON, not a JSON object with a string
``key`` and an ``outputs`` mapping of paths to fingerprints, or a symlink) is a
:class:`~teachers.errors.PipelineRecordError` telling the user to delete it, raised before
any stage starts. Treating it as "not up to date" would re-run a stage whose outputs may be
finished (a command without ``--resume`` would redo or overwrite that work); trusting it could
skip a stage. The error does neither: deleting the record (or ``--force``) re-runs the stage
by the user's choice. With ``force`` no record is read, and each is rewritten. Stage names are
checked again here (:func:`~teachers.pipeline.spec.check_stage_name`) for pipelines not made by
:func:`load_pipeline`.

Fingerprints: a shard-set directory (one with ``manifest.json``) is its manifest's sha256; any
other directory is the sha256 of its files' relative paths and contents, leaving out logs,
``timing.csv`` and the runner's own records; a file is its sha256.

Shards: a manifest's sha256 holds its shards' sha256, but a shard swapped for another set's
shard leaves the manifest as it was. So every shard of a stage's input and output sets is
checked against its manifest (:func:`~teachers.data.formats.shards.verify_listed_shards`:
inside the set, a regular file, the recorded size and sha256) when the stage is recorded and
whenever it would be skipped; a mismatch is a :class:`~teachers.errors.ShardIntegrityError`
naming the shard and both digests, which stops the run (re-running the stage would not
repair a set its writer holds finished). To keep the skip check cheap for large sets the
record keeps, per set and shard, ``[size, mtime_ns, inode, sha256]`` as last verified
(``shards``); a shard whose size, mtime or inode differs from it is hashed again, the others
cost one ``stat``. A record written before this has every shard hashed once, then the entry
written in.
"""

from __future__ import annotations

import hashlib
import heapq
import json
import multiprocessing
import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from teachers.data.formats.shards import (
    atomic_write_json,
    file_sha256,
    make_output_dir,
    verify_listed_shards,
)
from teachers.errors import OutputPathError, PipelineRecordError, TeachersError
from teachers.pipeline.logfile import atomic_log
from teachers.pipeline.spec import (
    Pipeline,
    Stage,
    check_stage_name,
    dependencies,
    load_pipeline,
)

__all__ = ["Pipeline", "Stage", "StageFailedError", "fingerprint", "load_pipeline",
           "run_pipeline", "stage_is_current"]

_IGNORED_NAMES = {"timing.csv", ".pipeline", "logs"}
_IGNORED_SUFFIXES = (".log", ".tmp")
#: Lines of a failed stage's log shown when its output was not streamed.
_TAIL_LINES = 20


class StageFailedError(TeachersError):
    """A pipeline stage's command exited with a non-zero status."""


def fingerprint(path: Path) -> str:
    """Content fingerprint of a file or directory (see the module docstring)."""
    if not path.exists():
        return "missing"
    if path.is_file():
        return file_sha256(path)
    manifest = path / "manifest.json"
    if manifest.exists():
        return "manifest:" + file_sha256(manifest)
    digest = hashlib.sha256()
    for root, dirs, files in os.walk(path):
        dirs[:] = sorted(d for d in dirs if d not in _IGNORED_NAMES)
        for name in sorted(files):
            if name in _IGNORED_NAMES or name.endswith(_IGNORED_SUFFIXES):
                continue
            full = Path(root) / name
            digest.update(str(full.relative_to(path)).encode() + b"\0")
            digest.update(file_sha256(full).encode())
    return digest.hexdigest()


def _stage_key(stage: Stage) -> str:
    payload = {"run": stage.run, "inputs": {p: fingerprint(Path(p)) for p in stage.inputs}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _outputs_key(stage: Stage) -> dict[str, str]:
    return {p: fingerprint(Path(p)) for p in stage.outputs}


def _stage_file(directory: Path, stage: Stage, suffix: str) -> Path:
    """``directory/<name><suffix>``, the name checked to be a plain file name."""
    check_stage_name(stage.name, f"stage {stage.name!r}")
    return directory / f"{stage.name}{suffix}"


def _read_record(stage: Stage, record_dir: Path) -> dict[str, Any] | None:
    """The stage's record (None: there is none); see the module docstring.

    Raises:
        PipelineRecordError: The record is a symlink, not JSON, or not of the runner's shape.
    """
    path = _stage_file(record_dir, stage, ".json")
    remedy = (f"delete it to run stage {stage.name!r} again (or run with --force), after "
              "checking its outputs")
    if path.is_symlink():
        raise PipelineRecordError(f"{path}: the record of stage {stage.name!r} is a symbolic "
                                  f"link, not a record this runner wrote; {remedy}")
    if not path.exists():
        return None
    try:
        old = json.loads(path.read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PipelineRecordError(f"{path}: the record of stage {stage.name!r} is not valid "
                                  f"JSON ({err}); {remedy}") from err
    outputs = old.get("outputs") if isinstance(old, dict) else None
    if not (isinstance(old, dict) and isinstance(old.get("key"), str)
            and isinstance(outputs, dict)
            and all(isinstance(v, str) for v in outputs.values())):
        raise PipelineRecordError(f"{path}: the record of stage {stage.name!r} is "
                                  f"{type(old).__name__} {str(old)[:60]!r}, expected a JSON "
                                  "object with a string 'key' and an 'outputs' mapping of "
                                  f"paths to fingerprints; {remedy}")
    return old


def _shard_sets(stage: Stage) -> list[str]:
    """The stage's inputs and outputs that are shard sets (fingerprinted by their manifest)."""
    paths = dict.fromkeys([*stage.inputs, *stage.outputs])
    return [p for p in paths if Path(p).is_dir() and (Path(p) / "manifest.json").exists()]


def _verified_shards(stage: Stage, known: Any) -> dict[str, dict[str, list[Any]]]:
    """Every shard of the stage's shard sets checked against its manifest (module docstring).

    ``known`` is a record's ``shards`` entry (anything else: hash every shard); returns the
    entry to record.

    Raises:
        ShardIntegrityError: A shard is not the one its manifest records.
        InputFormatError: A set's manifest is malformed, or a listed shard is missing.
    """
    known = known if isinstance(known, dict) else {}
    return {p: verify_listed_shards(Path(p), known.get(p)) for p in _shard_sets(stage)}


def stage_is_current(stage: Stage, record_dir: Path) -> bool:
    """Whether the stage's record matches its current command, inputs and outputs.

    A stage found current also has its shard sets' shards checked against their manifests
    (hashing only shards changed on disk since the record; module docstring); a record
    without those checks (written before them) gets them written in.

    Raises:
        PipelineRecordError: The record is not one the runner wrote (module docstring).
        ShardIntegrityError: A shard of an input or output set is not the one its manifest
            records (a shard of another set swapped in).
    """
    old = _read_record(stage, record_dir)
    if old is None:
        return False
    if not (old.get("key") == _stage_key(stage) and old.get("outputs") == _outputs_key(stage)
            and all(v != "missing" for v in old.get("outputs", {}).values())):
        return False
    shards = _verified_shards(stage, old.get("shards"))
    if shards != old.get("shards"):
        atomic_write_json(_stage_file(record_dir, stage, ".json"), {**old, "shards": shards})
    return True


def _environment() -> dict[str, str]:
    return {**os.environ, "TEACHERS_NO_PROGRESS": os.environ.get("TEACHERS_NO_PROGRESS", "1")}


def _run_streamed(stage: Stage, log_path: Path, echo: Callable[[str], Any]) -> int:
    """Run a stage in a fresh subprocess, its output echoed and logged; its exit status."""
    with atomic_log(log_path) as log:
        proc = subprocess.Popen([sys.executable, "-m", "teachers", *stage.run],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=_environment())
        assert proc.stdout is not None
        for line in proc.stdout:
            log.write(line)
            log.flush()
            echo(f"    {line.rstrip()}")
        return proc.wait()


def _record(stage: Stage, record_dir: Path, started: float, seconds: float) -> None:
    path = _stage_file(record_dir, stage, ".json")
    try:  # the shards the previous record verified need no second hash if unchanged
        previous = json.loads(path.read_bytes()).get("shards") if path.is_file() else None
    except (OSError, ValueError, AttributeError):
        previous = None
    atomic_write_json(path, {"key": _stage_key(stage), "outputs": _outputs_key(stage),
                             "run": list(stage.run), "started": started, "seconds": seconds,
                             "shards": _verified_shards(stage, previous)})


def check_own_dir(path: Path) -> None:
    """Refuse a ``logs`` or ``.pipeline`` path in the workdir that is a link or not a folder.

    The runner writes there; a symbolic link (to a folder or not) would send the stage logs
    and records into whatever it points at, so it is refused, never followed.

    Raises:
        OutputPathError: ``path`` is a symbolic link, or exists and is not a directory.
    """
    if path.is_symlink():
        raise OutputPathError(f"{path}: is a symbolic link (to {os.readlink(path)}), expected "
                              "a directory of the workdir itself: the runner writes stage "
                              "logs and records there and never through a link; remove the "
                              "link")
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{path}: exists and is not a directory, expected the "
                              "directory where the runner keeps stage logs and records")


def run_pipeline(pipeline: Pipeline, force: bool = False, echo: Any = print, jobs: int = 1,
                 on_done: Callable[[Stage, float, float], None] | None = None) -> list[str]:
    """Run every stage that is not up to date, after the stages it depends on.

    Args:
        pipeline: The parsed pipeline.
        force: Run every stage even when up to date.
        echo: Where progress lines go.
        jobs: Stages run at once (1: one after the other in file order, output streamed).
        on_done: Called with (stage, start time.time(), seconds) after each stage that ran.

    Returns:
        Names of the stages that ran, in the order they finished.

    Raises:
        StageFailedError: A stage exited non-zero (its log file is named).
        PipelineRecordError: A stage's record is not one the runner wrote (before any stage
            starts).
        ConfigError: A stage name is not a plain file name.
        OutputPathError: The log directory cannot be made, or it or the record directory
            is a symbolic link or not a directory (:func:`check_own_dir`).
    """
    record_dir = pipeline.workdir / ".pipeline"
    log_dir = pipeline.workdir / "logs"
    for own in (record_dir, log_dir):
        check_own_dir(own)
    stages = list(pipeline.stages)
    for stage in stages:
        check_stage_name(stage.name, f"pipeline {pipeline.name!r}: stage {stage.name!r}")
        if not force:
            _read_record(stage, record_dir)  # a bad record stops the run before it starts
    make_output_dir(log_dir)
    number = {s.name: i for i, s in enumerate(stages, start=1)}
    deps = dependencies(stages)

    def label(stage: Stage) -> str:
        return f"[{number[stage.name]}/{len(stages)}] {stage.name}"

    def finished(stage: Stage, code: int, started: float, seconds: float) -> None:
        log_path = _stage_file(log_dir, stage, ".log")
        if code != 0:
            if jobs > 1 and log_path.exists():
                for line in log_path.read_text().splitlines()[-_TAIL_LINES:]:
                    echo(f"    {line}")
            raise StageFailedError(f"stage {stage.name} failed with exit code {code}; "
                                   f"see {log_path}")
        _record(stage, record_dir, started, seconds)
        echo(f"{label(stage)}: done in {seconds:.1f} s")
        if on_done is not None:
            on_done(stage, started, seconds)

    ran: list[str] = []
    if jobs <= 1:
        for stage in stages:
            if not force and stage_is_current(stage, record_dir):
                echo(f"{label(stage)}: up to date, skipped")
                continue
            echo(f"{label(stage)}: teachers {' '.join(stage.run)}")
            started, t0 = time.time(), time.perf_counter()
            code = _run_streamed(stage, _stage_file(log_dir, stage, ".log"), echo)
            finished(stage, code, started, time.perf_counter() - t0)
            ran.append(stage.name)
        return ran

    from teachers.pipeline.worker import run_in_worker

    # Ready stages by file position; a stage is ready once all it waits for are done.
    waiting = {s.name: len(deps[s.name]) for s in stages}
    dependents: dict[str, list[int]] = {}
    for i, s in enumerate(stages):
        for name in deps[s.name]:
            dependents.setdefault(name, []).append(i)
    ready_at = [i for i, s in enumerate(stages) if not waiting[s.name]]

    def mark_done(name: str) -> None:
        for i in dependents.get(name, ()):
            waiting[stages[i].name] -= 1
            if not waiting[stages[i].name]:
                heapq.heappush(ready_at, i)

    running: dict[Future[int], tuple[Stage, float, float]] = {}
    failure: StageFailedError | None = None
    os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")  # inherited by the workers
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        while True:
            while failure is None and len(running) < jobs:
                if not ready_at:
                    break
                ready = stages[heapq.heappop(ready_at)]
                if not force and stage_is_current(ready, record_dir):
                    echo(f"{label(ready)}: up to date, skipped")
                    mark_done(ready.name)
                    continue
                echo(f"{label(ready)}: teachers {' '.join(ready.run)}")
                future = pool.submit(run_in_worker, list(ready.run),
                                     str(_stage_file(log_dir, ready, ".log")))
                running[future] = (ready, time.time(), time.perf_counter())
            if not running:
                break
            complete, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in complete:
                stage, started, t0 = running.pop(future)
                try:
                    code = future.result()
                except Exception as err:  # noqa: BLE001 - a dead worker fails its stage
                    echo(f"{label(stage)}: worker failed: {type(err).__name__}: {err}")
                    code = -1
                try:
                    finished(stage, code, started, time.perf_counter() - t0)
                except StageFailedError as err:
                    failure = failure or err
                    continue
                mark_done(stage.name)
                ran.append(stage.name)
    if failure is not None:
        raise failure
    return ran
