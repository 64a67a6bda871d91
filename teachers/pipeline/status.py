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
  time since the log was last written and its last line tell the two apart.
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
from teachers.pipeline.spec import Pipeline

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
        idle_s: ``started``: seconds since its temporary log was last written; else None.
        last_line: ``started``: the last non-empty line of that log ("" if none yet).
    """

    name: str
    state: str
    seconds: float | None = None
    idle_s: float | None = None
    last_line: str = ""


def _last_line(path: Path) -> str:
    """The last non-empty line of a log, of its progress-bar redraws (carriage returns) the last."""
    with path.open("rb") as handle:
        handle.seek(0, 2)
        size = handle.tell()
        handle.seek(max(0, size - 4096))
        tail = handle.read().decode("utf-8", errors="replace")
    lines = [line.split("\r")[-1].strip() for line in tail.splitlines()]
    return next((line for line in reversed(lines) if line), "")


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
        temps = sorted(log_dir.glob(f".{log.name}.*.tmp"), key=lambda p: p.stat().st_mtime)
        if temps:
            newest = temps[-1]
            states.append(StageStatus(stage.name, "started",
                                      idle_s=max(0.0, now - newest.stat().st_mtime),
                                      last_line=_last_line(newest)))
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
            detail = (f"log written {_duration(s.idle_s)} ago"
                      + (f": {s.last_line[:100]}" if s.last_line else ""))
        else:
            detail = ""
        lines.append(f"  {s.name:<{width}}  {s.state:<7}  {detail}".rstrip())
    counts = {state: sum(s.state == state for s in states) for state in STATES}
    done_s = sum(s.seconds or 0.0 for s in states if s.state == "done")
    lines.append(", ".join(f"{counts[state]} {state}" for state in STATES)
                 + f" of {len(states)} stages; the done ones ran {_duration(done_s)}")
    return "\n".join(lines) + "\n"
