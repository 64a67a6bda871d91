"""Where a pipeline stands: each stage done, to run, changed since its run, or started.

``teachers pipeline status FILE`` reads what :mod:`teachers.pipeline.runner` leaves in the
workdir and starts nothing, so a long resumable run (an ablation of several hours, resumed over
several sessions) can be checked while it runs or after it was stopped:

- ``done``: the stage's record matches its command, inputs and outputs
  (:func:`~teachers.pipeline.runner.stage_is_current`, the runner's own skip rule, shards
  included); the record's duration is shown.
- ``started``: not done, and a temporary log ``logs/.<stage>.log.XXXX.tmp`` is there: the stage
  is running now, or its run was killed before it ended (the runner renames the temporary log
  over the log whenever a stage ends, so only a run in flight or a killed one leaves one). The
  time since the stage last wrote a log and that log's last line tell the two apart; the logs
  read are the temporary one and the training log (``train.log``) of each output's run
  folder (an output that is a folder, or the folder of an output file), since a training stage
  run by the pipeline writes its epochs there and not to its stage log.
- ``changed``: a record is there but its command, inputs or outputs differ: the stage runs again.
- ``to run``: no record.

The one write is the runner's own: a done stage whose record lacks the shard checks gets them
written in, as a run would (:func:`~teachers.pipeline.runner.stage_is_current`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from teachers.pipeline.runner import _read_record, _stage_file, check_own_dir, stage_is_current
from teachers.pipeline.spec import Pipeline, Stage
from teachers.train.run_dir import LOG_NAME

__all__ = ["STATES", "StageStatus", "format_status", "pipeline_status"]

#: The states, in the order the summary counts them.
STATES = ("done", "started", "changed", "to run")


@dataclass(frozen=True)
class StageStatus:
    """One stage's state.

    Attributes:
        name: The stage's name.
        state: One of :data:`STATES`.
        seconds: ``done``: the recorded duration of its run (s); else None.
        idle_s: ``started``: seconds since its newest log was last written; else None.
        last_line: ``started``: the last non-empty line of that log ("" if none yet).
        log: ``started``: that log's path; else None.
    """

    name: str
    state: str
    seconds: float | None = None
    idle_s: float | None = None
    last_line: str = ""
    log: Path | None = None


def _last_line(path: Path) -> str:
    """The last non-empty line of a log, of its progress-bar redraws (carriage returns) the last."""
    with path.open("rb") as handle:
        handle.seek(0, 2)
        size = handle.tell()
        handle.seek(max(0, size - 4096))
        tail = handle.read().decode("utf-8", errors="replace")
    lines = [line.split("\r")[-1].strip() for line in tail.splitlines()]
    return next((line for line in reversed(lines) if line), "")


def _run_logs(stage: Stage) -> list[Path]:
    """The training logs of the stage's output run folders that exist."""
    folders = {Path(o) if Path(o).is_dir() else Path(o).parent for o in stage.outputs}
    return [f / LOG_NAME for f in sorted(folders) if (f / LOG_NAME).is_file()]


def pipeline_status(pipeline: Pipeline, now: float | None = None) -> list[StageStatus]:
    """Every stage's state, in file order (see the module docstring).

    Args:
        pipeline: The parsed pipeline (its workdir as the run used it).
        now: The time to measure ``idle_s`` from (``time.time()``; for tests).

    Raises:
        PipelineRecordError: A record is not one the runner wrote.
        ShardIntegrityError: A done stage's shard is not the one its manifest records.
        OutputPathError: The workdir's ``logs`` or ``.pipeline`` is a link or not a folder.
    """
    record_dir, log_dir = pipeline.workdir / ".pipeline", pipeline.workdir / "logs"
    for own in (record_dir, log_dir):
        check_own_dir(own)
    now = time.time() if now is None else now
    states = []
    for stage in pipeline.stages:
        record = _read_record(stage, record_dir)
        if record is not None and stage_is_current(stage, record_dir):
            seconds = record.get("seconds")
            states.append(StageStatus(stage.name, "done",
                                      float(seconds) if isinstance(seconds, int | float)
                                      else None))
            continue
        log = _stage_file(log_dir, stage, ".log")
        temps = list(log_dir.glob(f".{log.name}.*.tmp"))
        if temps:
            newest = max([*temps, *_run_logs(stage)], key=lambda p: p.stat().st_mtime)
            states.append(StageStatus(stage.name, "started",
                                      idle_s=max(0.0, now - newest.stat().st_mtime),
                                      last_line=_last_line(newest), log=newest))
        else:
            states.append(StageStatus(stage.name, "to run" if record is None else "changed"))
    return states


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def format_status(pipeline: Pipeline, states: list[StageStatus]) -> str:
    """The states as text: one line per stage, then the counts and the done stages' time."""
    width = max(len(s.name) for s in states)
    lines = [f"{pipeline.name} (workdir {pipeline.workdir})"]
    for s in states:
        if s.state == "done":
            detail = "" if s.seconds is None else f"ran {_duration(s.seconds)}"
        elif s.state == "started":
            assert s.idle_s is not None
            where = "" if s.log is None or s.log.name.endswith(".tmp") else f" ({s.log})"
            detail = (f"log{where} written {_duration(s.idle_s)} ago"
                      + (f": {s.last_line[:100]}" if s.last_line else ""))
        else:
            detail = ""
        lines.append(f"  {s.name:<{width}}  {s.state:<7}  {detail}".rstrip())
    counts = {state: sum(s.state == state for s in states) for state in STATES}
    done_s = sum(s.seconds or 0.0 for s in states if s.state == "done")
    lines.append(", ".join(f"{counts[state]} {state}" for state in STATES)
                 + f" of {len(states)} stages; the done ones ran {_duration(done_s)}")
    return "\n".join(lines) + "\n"
