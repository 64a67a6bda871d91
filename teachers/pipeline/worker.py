"""Run one ``teachers`` command inside a reusable worker process (the runner's ``--jobs N``).

A worker imports the package once and runs stage after stage in-process, as loky workers
ran the jobs of ``teachers ablate`` before it was a pipeline: the process start and the
imports (about 2 s each) are paid once per worker, not once per stage. While a stage runs,
file descriptors 1 and 2 of the worker point at the stage's log file (a temporary file beside
it, renamed over it when the stage ends: :func:`teachers.pipeline.logfile.atomic_log`).
"""

from __future__ import annotations

import os
import runpy
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from teachers.pipeline.logfile import atomic_log


def run_in_worker(args: Sequence[str], log_path: str) -> int:
    """Run ``teachers ARGS`` here with its output in ``log_path``; return its exit status.

    The command runs as ``python -m teachers ARGS`` would (:func:`runpy.run_module` of the
    package's ``__main__``): the pipeline invokes the command line as a program, in a
    subprocess or here, and imports nothing of :mod:`teachers.cli`.
    """
    os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")
    sys.stdout.flush()
    sys.stderr.flush()
    saved_argv = sys.argv
    with atomic_log(Path(log_path)) as log:
        saved = os.dup(1), os.dup(2)
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        sys.argv = ["teachers", *args]
        try:
            runpy.run_module("teachers", run_name="__main__", alter_sys=False)
            code = 0
        except SystemExit as err:
            code = err.code if isinstance(err.code, int) else (0 if err.code is None else 1)
        except BaseException:  # noqa: BLE001 - a stage's crash is its exit status, as in a subprocess
            traceback.print_exc()
            code = 1
        finally:
            sys.argv = saved_argv
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
    return code
