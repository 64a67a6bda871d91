"""Run a ``teachers`` command, SIGKILL it at seeded random moments, watch what it leaves behind.

:func:`kill_loop` starts the real CLI in its own process group, kills the whole group (SUMO,
loky workers and all) after a random delay drawn from ``[0, duration_s]``, and repeats; a
watcher thread meanwhile checks the output directories many times a second: every file under a
final name (anything but ``.*.tmp``) that is Parquet must be readable by pyarrow, JSON must
parse, a checkpoint must be a complete zip archive. A final run then goes to completion.
:func:`tree_bytes` and :func:`compare_trees` check the result against an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq

#: Files whose content varies between runs by design (documented in docs/FAULTS.md).
NON_DETERMINISTIC = {"timing.csv", "train.log"}
NON_DETERMINISTIC_SUFFIXES = (".log",)


def fast_env(**extra: str) -> dict[str, str]:
    """The environment of a fast, quiet, single-threaded CLI run."""
    env = dict(os.environ)
    env.update({"TEACHERS_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                "PYTHONHASHSEED": "0"})
    env.update(extra)
    return env


def cli(*args: str) -> list[str]:
    """The argv of ``python -m teachers ARGS``."""
    return [sys.executable, "-m", "teachers", *args]


def is_temp(path: Path) -> bool:
    """Whether ``path`` is an atomic writer's temporary file (``.name.XXXX.tmp``)."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


def is_ignored(path: Path) -> bool:
    """Whether ``path`` is left out of byte comparisons (temporary or non-deterministic)."""
    return is_temp(path) or path.name in NON_DETERMINISTIC or \
        path.name.endswith(NON_DETERMINISTIC_SUFFIXES)


def check_final_file(path: Path) -> str | None:
    """Why a file under its final name is not complete, or None where it is."""
    try:
        if path.suffix == ".parquet":
            pq.read_table(path)
        elif path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".pt":
            with zipfile.ZipFile(path) as archive:
                bad = archive.testzip()
            if bad is not None:
                return f"{path}: zip member {bad} is corrupt"
    except FileNotFoundError:
        return None  # replaced or removed between listing and reading: not a partial file
    except Exception as err:  # any failure to read is what the watcher reports
        return f"{path}: {type(err).__name__}: {err}"
    return None


@dataclass
class Watcher:
    """Polls directories while a process runs; collects files seen partial under final names."""

    roots: list[Path]
    problems: list[str] = field(default_factory=list)
    polls: int = 0
    files_checked: int = 0
    races: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def scan(self) -> None:
        """Check every final-named file under the roots once."""
        self.polls += 1
        for root in self.roots:
            if not root.exists():
                continue
            for path in root.rglob("*"):
                if is_temp(path) or path.suffix not in (".parquet", ".json", ".pt"):
                    continue
                self.files_checked += 1
                problem = check_final_file(path)
                if problem:
                    self.problems.append(problem)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.scan()
            except OSError:
                self.races += 1  # a directory removed while listed (a round's reset)
            self._stop.wait(0.02)

    def __enter__(self) -> Watcher:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._thread is not None
        if not self._thread.is_alive():
            self.problems.append("the watcher thread died: files went unchecked")
        self._stop.set()
        self._thread.join()
        self.scan()


@dataclass
class KillReport:
    """What a kill loop did.

    Attributes:
        attempts: Runs started with a kill scheduled.
        kills: Runs actually killed while running (the rest finished before their delay).
        delays_s: The drawn delays.
        final_rc: Exit status of the last final (uninterrupted) run.
        final_stderr: Its stderr.
        problems: Partial files seen under final names, failed final runs, differences.
        polls: Directory scans made by the watcher.
        kills_survived: Kills in rounds whose resumed result matched the reference.
        rounds: Rounds run (each from empty outputs, resumed to the end and verified).
        kills_mid_write: Kills that found some output already under a final name (the others
            hit the process before its first write, e.g. while importing).
    """

    attempts: int = 0
    kills: int = 0
    kills_mid_write: int = 0
    kills_survived: int = 0
    rounds: int = 0
    delays_s: list[float] = field(default_factory=list)
    final_rc: int = -1
    final_stderr: str = ""
    problems: list[str] = field(default_factory=list)
    polls: int = 0


def _start(argv: list[str], cwd: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    # The process leads its own session, so its group holds exactly its children too.
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def run_once(argv: list[str], cwd: Path, env: dict[str, str], timeout_s: float = 300.0,
             ) -> subprocess.CompletedProcess[str]:
    """Run a command to completion (stdout and stderr captured as text)."""
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s, check=False)


def kill_loop(argv: list[str], cwd: Path, watch: list[Path], kills: int, duration_s: float,
              rng: random.Random, verify: Callable[[], list[str]],
              env: dict[str, str] | None = None, per_round: int = 3,
              timeout_s: float = 300.0) -> KillReport:
    """Deliver ``kills`` SIGKILLs to ``argv`` in rounds, each round resumed to the end and checked.

    A round starts from empty output directories and SIGKILLs the command after a delay drawn
    uniformly from [0, duration_s], up to ``per_round`` times in a row (a run that finishes
    before its delay ends the round early: resumed runs have less left to do), then runs it to
    completion and calls ``verify``. Rounds repeat until ``kills`` kills were delivered (at
    most ``4 * kills + 4`` starts).

    Args:
        argv: The command (see :func:`cli`).
        cwd: Its working directory.
        watch: Output directories: emptied before each round, scanned by the watcher.
        kills: Kills to deliver.
        duration_s: Measured uninterrupted wall time.
        rng: Seeded source of the delays.
        verify: Called after each round's final run; returns differences from the reference.
        env: Environment (default :func:`fast_env`).
        per_round: Kills in a row before a round's final run.
        timeout_s: Limit of a final run.

    Returns:
        The report; ``problems`` lists partial files seen under final names, failed final
        runs and differences found by ``verify``.
    """
    env = env or fast_env()
    report = KillReport()
    with Watcher(list(watch)) as watcher:
        while report.kills < kills and report.attempts < 4 * kills + 4:
            for root in watch:
                shutil.rmtree(root, ignore_errors=True)
            round_kills = 0
            while round_kills < per_round and report.kills < kills:
                delay = rng.uniform(0.0, duration_s)
                report.delays_s.append(delay)
                report.attempts += 1
                proc = _start(argv, cwd, env)
                try:
                    proc.wait(timeout=delay)
                except subprocess.TimeoutExpired:
                    written = any(not is_temp(p) for root in watch if root.exists()
                                  for p in root.rglob("*") if p.is_file())
                    _kill_group(proc)
                    report.kills += 1
                    round_kills += 1
                    report.kills_mid_write += written
                    continue
                finally:
                    if proc.stderr is not None:
                        proc.stderr.close()
                _kill_group(proc)  # finished before its delay; reap any child it left
                break
            final = run_once(argv, cwd, env, timeout_s)
            report.rounds += 1
            report.final_rc, report.final_stderr = final.returncode, final.stderr
            if final.returncode != 0:
                report.problems.append(f"round {report.rounds}: final run exited "
                                       f"{final.returncode}: {final.stderr[-1000:]}")
                break
            diffs = verify()
            if diffs:
                report.problems += [f"round {report.rounds}: {d}" for d in diffs]
                break
            report.kills_survived = report.kills
    report.problems += list(watcher.problems)
    report.polls = watcher.polls
    return report


def tree_bytes(root: Path) -> dict[str, bytes]:
    """Relative path -> bytes of every compared file under ``root``."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not is_ignored(p)}


def _zip_entries(data: bytes) -> dict[str, bytes]:
    import io

    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        # torch.save names entries <archive>/...; the archive name is the file's stem.
        return {name.split("/", 1)[-1]: archive.read(name) for name in archive.namelist()}


def compare_trees(ref: Path, got: Path, replace: tuple[bytes, bytes] | None = None,
                  ) -> list[str]:
    """Differences between two output trees, as readable lines (empty: identical).

    Args:
        ref: The reference tree.
        got: The tree to check.
        replace: ``(ref_root, got_root)``: byte strings of equal length substituted in the
            reference's bytes before comparing (runs in two directories embed their own
            absolute paths in configs). Checkpoints (zip archives, whose CRCs cover those
            paths) are compared entry by entry.
    """
    a, b = tree_bytes(ref), tree_bytes(got)
    diffs = [f"only in {ref}: {k}" for k in sorted(set(a) - set(b))]
    diffs += [f"only in {got}: {k}" for k in sorted(set(b) - set(a))]
    for name in sorted(set(a) & set(b)):
        left, right = a[name], b[name]
        if left == right:
            continue
        if replace is not None:
            if name.endswith(".pt"):
                # torch derives .data/serialization_id from the entries' CRCs: it differs
                # exactly when an entry does, so it is left out here.
                za, zb = _zip_entries(left), _zip_entries(right)
                if za.keys() == zb.keys() and all(
                        za[k].replace(*replace) == zb[k] for k in za
                        if k != ".data/serialization_id"):
                    continue
            elif left.replace(*replace) == right:
                continue
        diffs.append(f"differs: {name} ({len(left)} vs {len(right)} bytes)")
    return diffs


def temp_leftovers(root: Path) -> list[Path]:
    """Temporary files a killed writer left (hidden, never read by any stage)."""
    return sorted(p for p in root.rglob("*") if is_temp(p))


def timed(argv: list[str], cwd: Path, env: dict[str, str] | None = None,
          timeout_s: float = 300.0) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Wall time and result of one uninterrupted run."""
    started = time.perf_counter()
    done = run_once(argv, cwd, env or fast_env(), timeout_s)
    return time.perf_counter() - started, done


# ----------------------------------------------------------------------------- forking runner

_ZYGOTE = r"""
import json, os, runpy, sys, traceback
import pyarrow.parquet, torch  # the heavy imports, done once
import teachers.cli.main  # noqa: F401  (the command tree)
for line in sys.stdin:
    req = json.loads(line)
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.chdir(req["cwd"])
            os.environ.clear()
            os.environ.update(req["env"])
            for fd, name in ((1, "stdout"), (2, "stderr")):
                os.dup2(os.open(req[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
            sys.argv = [req["argv0"], *req["args"]]
            try:
                runpy.run_module("teachers", run_name="__main__", alter_sys=True)
                code = 0
            except SystemExit as exit_:
                if exit_.code is None or isinstance(exit_.code, int):
                    code = exit_.code or 0
                else:
                    print(exit_.code, file=sys.stderr)
            except BaseException:
                traceback.print_exc()  # what the interpreter prints for an uncaught error
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    print(json.dumps({"rc": os.waitstatus_to_exitcode(status)}), flush=True)
"""


class ForkingRunner:
    """Runs ``python -m teachers ARGS`` as a fork of an interpreter that imported it once.

    Each run is a fresh process with real stdout/stderr file descriptors, executing the
    package's ``__main__`` module exactly as ``python -m teachers`` does (the real ``main()``
    error boundary; an uncaught exception prints its traceback and exits 1), without paying
    the interpreter start and the torch/pyarrow imports again. Set TEACHERS_FAULT_SUBPROCESS=1
    to run plain subprocesses instead.
    """

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.proc = subprocess.Popen([sys.executable, "-c", _ZYGOTE], env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.lock = threading.Lock()

    def run(self, args: list[str], cwd: Path, env: dict[str, str] | None = None,
            ) -> subprocess.CompletedProcess[str]:
        """Run one command; stdout and stderr come back as text."""
        out, err = cwd / ".stdout.log", cwd / ".stderr.log"
        request = {"args": args, "cwd": str(cwd), "env": env or self.env,
                   "argv0": str(Path(str(__import__("teachers").__file__)).parent / "__main__.py"),
                   "stdout": str(out), "stderr": str(err)}
        with self.lock:
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self.proc.stdin.write(json.dumps(request) + "\n")
            self.proc.stdin.flush()
            reply = self.proc.stdout.readline()
        if not reply:
            raise RuntimeError("the forking runner died")
        return subprocess.CompletedProcess(cli(*args), json.loads(reply)["rc"],
                                           out.read_text(), err.read_text())

    def close(self) -> None:
        """Stop the parent interpreter."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)
