"""The report of a tiny pipeline run: built twice with the same bytes, opened in Chromium.

The browser check runs Debian's ``chromium`` headless on ``index.html`` from disk: the page's
inline script records how many images decoded (``data-images-ok`` / ``data-images-broken``),
``--dump-dom`` returns the DOM after the load event, ``--enable-logging=stderr`` prints every
console message as a ``CONSOLE`` line, and ``--screenshot`` renders the page. ``.ci/run``
installs chromium where it is absent; without it the test fails, unless
``TEACHERS_NO_BROWSER=1``.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.errors import InputFormatError, MissingInputError
from teachers.report.inputs import read_curves, read_evaluation, row_roles, run_dirs
from tests.faults.conftest import PipelineInputs

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars"]


def build(run: Path, out: Path) -> Path:
    """``teachers report`` of the fixture's run into ``out``; returns index.html."""
    args = ["report", str(run / "ens"), "--student", str(run / "student"), "--eval",
            str(run / "eval"), "--shards", str(run / "sim"), "--predictions", str(run / "pred"),
            "--targets", str(run / "targets"), "--out", str(out)]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert f"wrote {out / 'index.html'}" in result.output
    return out / "index.html"


@pytest.fixture(scope="module")
def report_dirs(pipeline_inputs: PipelineInputs, tmp_path_factory: pytest.TempPathFactory,
                ) -> tuple[Path, Path]:
    """The report of the fixture's run, built twice into two directories."""
    run = pipeline_inputs.root / "first"
    base = tmp_path_factory.mktemp("report")
    build(run, base / "a")
    build(run, base / "b")
    return base / "a", base / "b"


def test_same_runs_give_the_same_page_and_images(report_dirs: tuple[Path, Path]) -> None:
    a, b = report_dirs
    assert (a / "index.html").read_bytes() == (b / "index.html").read_bytes()
    images = sorted(p.name for p in (a / "img").glob("*.png"))
    assert images == sorted(p.name for p in (b / "img").glob("*.png"))
    for name in images:
        assert (a / "img" / name).read_bytes() == (b / "img" / name).read_bytes(), name


def test_page_shows_every_section_and_only_local_images(report_dirs: tuple[Path, Path]) -> None:
    page = (report_dirs[0] / "index.html").read_text()
    for heading in ("1. Members, teachers and the student", "2. Training curves",
                    "3. Do the scores mean anything", "4. Where it fails", "5. Gallery",
                    "6. Teachers", "7. Temporal inconsistency (Fig. 4)"):
        assert f">{heading}</h2>" in page
    sources = re.findall(r'<img src="([^"]+)"', page)
    # curves, reliability, best-mode histogram, 3 breakdowns, 18 gallery panels, teachers, Fig 4
    assert len(sources) == 26
    assert all(s.startswith("img/") and (report_dirs[0] / s).is_file() for s in sources)
    assert "http://" not in page and "https://" not in page
    assert '<td class="best">' in page and "Split <strong>sim</strong>" in page


def _chromium() -> Path:
    if os.environ.get("TEACHERS_NO_BROWSER") == "1":
        pytest.skip("TEACHERS_NO_BROWSER=1")
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install -y "
                    "chromium; .ci/run does) or set TEACHERS_NO_BROWSER=1 to skip this test")
    return CHROMIUM


def test_page_opens_in_headless_chromium(report_dirs: tuple[Path, Path],
                                         tmp_path: Path) -> None:
    browser = _chromium()
    index = report_dirs[0] / "index.html"
    flags = [str(browser), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([*flags, "--enable-logging=stderr", "--v=0",
                          "--virtual-time-budget=10000", "--dump-dom", index.as_uri()],
                         capture_output=True, text=True, timeout=120, check=False)
    assert dom.returncode == 0, dom.stderr[-2000:]
    console = [line for line in dom.stderr.splitlines() if ":CONSOLE" in line]
    assert console == [], "\n".join(console)
    expected = len(re.findall(r"<img ", index.read_text()))
    ok = re.search(r'data-images-ok="(\d+)"', dom.stdout)
    broken = re.search(r'data-images-broken="([^"]*)"', dom.stdout)
    assert ok is not None and broken is not None, "the page's load script did not run"
    assert broken.group(1) == "" and int(ok.group(1)) == expected
    shot = tmp_path / "report.png"
    done = subprocess.run([*flags, "--window-size=1280,4000", f"--screenshot={shot}",
                           index.as_uri()], capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 50_000


def test_missing_inputs_are_named_errors(tmp_path: Path,
                                         pipeline_inputs: PipelineInputs) -> None:
    with pytest.raises(MissingInputError, match="metrics.json: missing"):
        read_evaluation(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"rows": {}}))
    with pytest.raises(InputFormatError, match="non-empty 'rows'"):
        read_evaluation(tmp_path)
    with pytest.raises(MissingInputError, match="no metrics.csv"):
        run_dirs([tmp_path])
    with pytest.raises(MissingInputError, match="metrics.csv: missing"):
        read_curves(tmp_path, "member")
    run = pipeline_inputs.root / "first"
    result = CliRunner().invoke(cli, ["report", "--eval", str(run / "eval"), "--shards",
                                      str(run / "sim" / "shard-00000.parquet"), "--out",
                                      str(tmp_path / "out")])
    assert isinstance(result.exception, InputFormatError)
    assert "scenarios, but" in str(result.exception)


@pytest.mark.parametrize(("rows", "checkpoints", "targets", "expected"), [
    (["ensemble (t)", "m0", "m1", "student"], ["e/m0/best.pt", "e/m1/best.pt", "student/best.pt"],
     ["t"], {"m0": "member", "m1": "member", "student": "student",
             "ensemble (t)": "teachers"}),
    (["a", "b", "teach"], ["x/a/best.pt", "x/b/best.pt"], ["t"],
     {"a": "member", "b": "member", "teach": "teachers"}),
    (["a", "b"], ["x/a/best.pt", "x/b/best.pt"], [], {"a": "member", "b": "member"}),
    (["constant velocity", "constant-velocity fan", "a", "teach"], ["x/a/best.pt"], ["t"],
     {"constant velocity": "baseline", "constant-velocity fan": "baseline", "a": "member",
      "teach": "teachers"}),
], ids=["evaluate-names", "renamed-target-row", "members-only", "with-baselines"])
def test_row_roles_table(rows: list[str], checkpoints: list[str], targets: list[str],
                         expected: dict[str, str]) -> None:
    evaluation = {"rows": {r: {} for r in rows}, "checkpoints": checkpoints, "targets": targets}
    student = Path("student") if "student" in rows else None
    assert row_roles(evaluation, student) == expected
    assert list(row_roles(evaluation, student)) == list(expected)


def test_report_shows_the_trivial_baselines(pipeline_inputs: PipelineInputs,
                                            tmp_path: Path) -> None:
    run = pipeline_inputs.root / "first"
    eval_dir = tmp_path / "eval"
    done = CliRunner().invoke(cli, [
        "evaluate", "--ensemble", str(run / "ens"), "--checkpoint", str(run / "student" /
                                                                        "best.pt"),
        "--targets", str(run / "targets"), "--shards", str(run / "sim"), "--baseline", "cv",
        "--baseline-val", str(run / "sim"), "--max-shift", "2", "--out", str(eval_dir)],
        catch_exceptions=False)
    assert done.exit_code == 0, done.output
    out = tmp_path / "page"
    result = CliRunner().invoke(cli, [
        "report", str(run / "ens"), "--student", str(run / "student"), "--eval", str(eval_dir),
        "--shards", str(run / "sim"), "--predictions", str(run / "pred"), "--targets",
        str(run / "targets"), "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    page = (out / "index.html").read_text()
    assert "constant velocity = trivial baseline (no learning)" in page
    assert "constant-velocity fan = trivial baseline (no learning)" in page
