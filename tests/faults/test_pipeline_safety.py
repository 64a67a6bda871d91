"""Pipeline-runner safety table: hostile or malformed pipeline files, records and logs.

Each case writes a pipeline file (and maybe a planted symlink or corrupt record) in a fresh
directory holding a ``victim/`` file, runs ``teachers pipeline run FILE --workdir DIR/w``
through click's CliRunner and checks: the named error (or success), the file and stage named in
its message, nothing outside the workdir created or changed (the victim intact), all within a
deadline (the over-sized sweeps used to run for minutes; an alarm turns that into a failure).
Stages that must not run use a command that fails at once (``no-such-command``), so a case
that slips through ends in :class:`StageFailedError`, not in work.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.errors import ConfigError, OutputPathError, PipelineRecordError
from teachers.pipeline.runner import StageFailedError

VICTIM = b"precious\n"
#: A stage command that exits non-zero at once (the runner's failure path, no work).
FAIL = "[no-such-command]"


def _nothing(work: Path) -> None:
    """No preparation."""


def _plant_record(text: bytes) -> Callable[[Path], None]:
    def setup(work: Path) -> None:
        (work / ".pipeline").mkdir(parents=True)
        (work / ".pipeline" / "a.json").write_bytes(text)

    return setup


def _link(where: str) -> Callable[[Path], None]:
    """A symlink at ``WORKDIR/<where>`` pointing at the victim."""

    def setup(work: Path) -> None:
        (work / where).parent.mkdir(parents=True)
        (work / where).symlink_to(work.parent / "victim" / "manifest.json")

    return setup


def _dir_link(where: str) -> Callable[[Path], None]:
    """A symlink at ``WORKDIR/<where>`` pointing at the victim's directory."""

    def setup(work: Path) -> None:
        work.mkdir(parents=True)
        (work / where).symlink_to(work.parent / "victim", target_is_directory=True)

    return setup


def _logs_is_a_file(work: Path) -> None:
    work.mkdir()
    (work / "logs").write_text("not a directory\n")


def _log_replaced(work: Path) -> None:
    log = work / "logs" / "a.log"
    assert not log.is_symlink()
    assert "teachers" in log.read_text()  # the output of `teachers --version`


def _sweep(name: str, values: list[int], extra: str = "") -> str:
    return (f"  - name: '{name}'\n    sweep: {{i: [{', '.join(map(str, values))}]}}\n"
            f"    run: {FAIL}\n{extra}")


@dataclass(frozen=True)
class Case:
    """One hostile or malformed pipeline.

    Attributes:
        id: Test id.
        text: The pipeline file (``@TMP@``: the case's directory).
        error: Expected exception class (None: the run succeeds).
        needles: Fragments the message must hold (``{file}``: the pipeline file, ``{work}``:
            the workdir, ``@TMP@``: the case's directory).
        setup: Prepares the workdir before the run (planted records, symlinks).
        args: Extra ``pipeline run`` arguments.
        check: Further checks of the workdir after the run.
        deadline_s: The run must end within this (an alarm fails it otherwise).
    """

    id: str
    text: str
    error: type[Exception] | None
    needles: tuple[str, ...] = ()
    setup: Callable[[Path], None] = _nothing
    args: tuple[str, ...] = ()
    check: Callable[[Path], None] = _nothing
    deadline_s: float = 60.0


CASES = [
    # 1. Stage names become paths.
    # Runs `teachers --version`: the old runner exited 0 after replacing the victim.
    Case("name-traversal", "stages:\n  - {name: ../../victim/manifest, run: [--version]}\n",
         ConfigError, ("{file}", "stage 0", "../../victim/manifest", "plain file name")),
    Case("name-slash", f"stages:\n  - {{name: a/b, run: {FAIL}}}\n",
         ConfigError, ("{file}", "stage 0", "'a/b'")),
    Case("name-absolute", f"stages:\n  - {{name: '@TMP@/abs', run: {FAIL}}}\n",
         ConfigError, ("{file}", "@TMP@/abs")),
    Case("name-dotdot-inside", f"stages:\n  - {{name: a..b, run: {FAIL}}}\n",
         ConfigError, ("{file}", "'a..b'")),
    Case("name-hidden", f"stages:\n  - {{name: .pipeline, run: {FAIL}}}\n",
         ConfigError, ("{file}", "'.pipeline'")),
    Case("name-space", f"stages:\n  - {{name: a b, run: {FAIL}}}\n",
         ConfigError, ("{file}", "'a b'")),
    Case("name-nul", f'stages:\n  - {{name: "a\\0b", run: {FAIL}}}\n',
         ConfigError, ("{file}", "stage 0")),
    Case("name-201-chars", f"stages:\n  - {{name: {'a' * 201}, run: {FAIL}}}\n",
         ConfigError, ("{file}", "201 characters", "at most 200")),
    Case("name-300-chars", f"stages:\n  - {{name: {'a' * 300}, run: {FAIL}}}\n",
         ConfigError, ("{file}", "300 characters")),
    Case("name-from-sweep",
         f"stages:\n  - {{name: 't-{{x}}', sweep: {{x: [ok, ../../../victim/manifest]}}, "
         f"run: {FAIL}}}\n",
         ConfigError, ("{file}", "stage 0 (t-{x})", "t-../../../victim/manifest")),
    Case("name-empty-from-sweep",
         f"stages:\n  - {{name: '{{x}}', sweep: [{{x: ''}}], run: {FAIL}}}\n",
         ConfigError, ("{file}", "stage 0 ({x})", "''")),
    Case("name-from-group-sweep",
         f"stages:\n  - sweep: {{s: [a, /b]}}\n    stages:\n      - {{name: 'p{{s}}', run: {FAIL}}}"
         "\n", ConfigError, ("{file}", "(group)", "'p/b'")),
    Case("name-from-var", f"stages:\n  - {{name: 's-{{v}}', run: {FAIL}}}\n",
         ConfigError, ("{file}", "s-../../victim/manifest"),
         args=("--var", "v=../../victim/manifest")),
    Case("log-symlink-replaced", "stages:\n  - {name: a, run: [--version]}\n", None,
         setup=_link("logs/a.log"), check=_log_replaced),
    Case("log-symlink-replaced-by-worker", "stages:\n  - {name: a, run: [--version]}\n", None,
         setup=_link("logs/a.log"), args=("--jobs", "2"), check=_log_replaced),
    Case("record-symlink", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "symbolic link", "delete it"),
         setup=_link(".pipeline/a.json")),
    # The runner's own directories as links: the logs and records would land in the victim.
    Case("logs-dir-symlink", "stages:\n  - {name: a, run: [--version]}\n", OutputPathError,
         ("{work}/logs", "symbolic link", "@TMP@/victim", "remove the link"),
         setup=_dir_link("logs")),
    Case("logs-dir-symlink-by-worker", "stages:\n  - {name: a, run: [--version]}\n",
         OutputPathError, ("{work}/logs", "symbolic link"), setup=_dir_link("logs"),
         args=("--jobs", "2")),
    Case("record-dir-symlink", "stages:\n  - {name: a, run: [--version]}\n", OutputPathError,
         ("{work}/.pipeline", "symbolic link", "@TMP@/victim"), setup=_dir_link(".pipeline")),
    Case("record-dir-symlink-forced", "stages:\n  - {name: a, run: [--version]}\n",
         OutputPathError, ("{work}/.pipeline", "symbolic link"), setup=_dir_link(".pipeline"),
         args=("--force",)),
    Case("logs-is-a-file", f"stages:\n  - {{name: a, run: {FAIL}}}\n", OutputPathError,
         ("{work}/logs",), setup=_logs_is_a_file),
    # 2. A string where a list belongs is read character by character.
    Case("inputs-string-root", f"stages:\n  - {{name: a, run: {FAIL}, inputs: /}}\n",
         ConfigError, ("{file}", "stage 0 (a)", "'inputs' must be a list of paths", "str")),
    Case("outputs-string", f"stages:\n  - {{name: a, run: {FAIL}, outputs: '{{workdir}}/o'}}\n",
         ConfigError, ("{file}", "stage 0 (a)", "'outputs' must be a list of paths")),
    Case("inputs-mapping", f"stages:\n  - {{name: a, run: {FAIL}, inputs: {{p: q}}}}\n",
         ConfigError, ("{file}", "stage 0 (a)", "'inputs' must be a list", "dict")),
    Case("inputs-nested-list", f"stages:\n  - {{name: a, run: {FAIL}, inputs: [[p, q]]}}\n",
         ConfigError, ("{file}", "stage 0 (a)", "an entry that is a list")),
    Case("after-string",
         f"stages:\n  - {{name: prep, run: {FAIL}}}\n  - {{name: b, run: {FAIL}, after: prep}}\n",
         ConfigError, ("{file}", "stage 1 (b)", "'after' must be a list of stage names")),
    Case("summary-string", f"stages:\n  - {{name: a, run: {FAIL}}}\nsummary: '{{workdir}}/r.md'\n",
         ConfigError, ("{file}", "'summary' must be a list of paths")),
    # 3. Vars of the wrong kind; records the runner did not write.
    Case("vars-list", f"vars: [a, b]\nstages:\n  - {{name: a, run: {FAIL}}}\n",
         ConfigError, ("{file}", "'vars' must be a mapping", "list")),
    Case("vars-scalar", f"vars: 3\nstages:\n  - {{name: a, run: {FAIL}}}\n",
         ConfigError, ("{file}", "'vars' must be a mapping", "int")),
    Case("record-invalid-json", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "'a'", "not valid JSON", "delete it"),
         setup=_plant_record(b'{"key": ')),
    Case("record-binary", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "not valid JSON", "delete it"),
         setup=_plant_record(b"\xff\xfe\x00garbage")),
    Case("record-list", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "list", "expected a JSON object", "delete it"),
         setup=_plant_record(b"[1, 2]\n")),
    Case("record-null", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "NoneType", "expected a JSON object"),
         setup=_plant_record(b"null\n")),
    Case("record-outputs-list", f"stages:\n  - {{name: a, run: {FAIL}}}\n", PipelineRecordError,
         ("{work}/.pipeline/a.json", "'outputs' mapping"),
         setup=_plant_record(b'{"key": "x", "outputs": ["a"]}\n')),
    Case("record-later-stage-stops-first",
         f"stages:\n  - {{name: first, run: {FAIL}}}\n  - {{name: a, run: {FAIL}}}\n",
         PipelineRecordError, ("{work}/.pipeline/a.json",), setup=_plant_record(b"{")),
    # 4. Sweeps: a cap on the stages, counted before expanding; linear checks below it.
    Case("sweep-just-over-cap",
         "stages:\n  - name: 't-{a}-{b}'\n    sweep: {a: [" + ", ".join(map(str, range(101)))
         + "], b: [" + ", ".join(map(str, range(100))) + f"]}}\n    run: {FAIL}\n",
         ConfigError, ("{file}", "10,100 stages", "more than the 10,000", "101 x 100 grid")),
    Case("sweep-million",
         "stages:\n  - name: 't-{a}-{b}'\n    sweep: {a: [" + ", ".join(map(str, range(1000)))
         + "], b: [" + ", ".join(map(str, range(1000))) + f"]}}\n    run: {FAIL}\n",
         ConfigError, ("{file}", "1,000,000 stages", "1000 x 1000 grid"), deadline_s=10.0),
    Case("sweep-group-times-stage",
         "stages:\n  - sweep: {g: [" + ", ".join(map(str, range(200))) + "]}\n    stages:\n"
         "      - {name: 'x-{g}-{i}', sweep: {i: [" + ", ".join(map(str, range(100)))
         + f"]}}, run: {FAIL}}}\n",
         ConfigError, ("{file}", "20,000 stages", "a group")),
    Case("sweep-10000-linear",
         "stages:\n" + _sweep("p-{i}", list(range(5000)), "    outputs: ['{workdir}/x/{i}']\n")
         + _sweep("c-{i}", list(range(5000)), "    inputs: ['{workdir}/x/{i}/part']\n"),
         StageFailedError, ("p-0.log",), deadline_s=30.0),
]


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise TimeoutError in the test if the block runs longer than ``seconds``."""

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _outside(root: Path, work: Path) -> dict[str, bytes]:
    """Every file and link under ``root`` but outside ``work``, with its content or target."""
    seen = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if Path(folder, d) != work]
        for name in files + [d for d in dirs if Path(folder, d).is_symlink()]:
            path = Path(folder, name)
            seen[str(path.relative_to(root))] = (os.readlink(path).encode() if path.is_symlink()
                                                 else path.read_bytes())
    return seen


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_pipeline_safety(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, case: Case) -> None:
    monkeypatch.chdir(tmp_path)  # relative paths a bad case might write land here
    (tmp_path / "victim").mkdir()
    (tmp_path / "victim" / "manifest.json").write_bytes(VICTIM)
    path = tmp_path / "p.yaml"
    path.write_text(case.text.replace("@TMP@", str(tmp_path)))
    work = tmp_path / "w"
    case.setup(work)
    before = _outside(tmp_path, work)
    with _deadline(case.deadline_s):
        result = CliRunner().invoke(cli, ["pipeline", "run", str(path), "--workdir", str(work),
                                          *case.args])
    assert _outside(tmp_path, work) == before, "a file outside the workdir was written"
    if case.error is None:
        assert result.exit_code == 0, result.output
    else:
        assert type(result.exception) is case.error, (result.exception, result.output)
        message = str(result.exception)
        for needle in case.needles:
            needle = needle.replace("{file}", str(path)).replace("{work}", str(work))
            assert needle.replace("@TMP@", str(tmp_path)) in message, message
    case.check(work)
