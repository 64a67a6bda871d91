"""The hardening issue's remaining cases, run as a user runs them: one ``error:`` line each.

Each row builds its input in a fresh directory, runs ``python -m teachers ...`` through the
forking runner (the real ``main()`` boundary) and checks: exit 1, exactly one stderr line
``error: <ExceptionName>: ...`` holding the path (and what was expected), no traceback, and
nothing written where the command would have written. Rows:

* non-UTF-8 names (bytes such as ``\\xff``, as ``os.fsdecode`` gives them): on the command
  line (a folder or file to read, an output folder) and found on disk (a predictions
  folder's member). pyarrow took them as text and failed with a ``UnicodeEncodeError``
  traceback (an AV2 folder, a shard set to inspect or train on, a member folder), or a run
  wrote under the name (``train --out``).
* a CommonRoad orientation of ``inf`` or ``1e12`` rad: commonroad-io brings it into
  [-2 pi, 2 pi] by subtracting 2 pi in a loop, which never ends (or runs for hours) before
  the reader's own bound (+-8 pi) is checked; these rows run as subprocesses with a timeout.
* a shard whose ``sample_rate_hz`` is 0, negative, NaN or inf (written with a manifest that
  matches, as a writer with that bug would): only the features checked it, so ``data
  inspect`` summarised the set; now :meth:`Scenario.validate` refuses it for every reader,
  and the message names the shard.
* a checkpoint with NaN weights (``evaluate``: a ``MetricInputError`` naming no file) or
  with a feature config whose buffers no machine holds (``features.max_agents=10**12``: a
  numpy ``MemoryError`` traceback asking for 146 TiB), a
  forecast file naming a scenario the shards lack (blamed on its K), a pipeline whose
  ``logs/`` is a link to another folder (written through): the in-process tables of
  test_checkpoint_safety.py, test_import_values.py and test_pipeline_safety.py hold the
  variants; these rows check what the user sees.

And the exit itself: a command that failed after reading a shard aborted in about one run in
five (exit 134, "terminate called without an active exception" after the error line):
:func:`test_an_error_after_a_shard_read_exits_cleanly` runs real interpreters, since the
forking runner's children leave with ``os._exit`` and never reach the shutdown that aborted.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from teachers.data.formats.shards import ShardSetSpec, write_scenario_shards
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.tools.import_predictions import ImportFormat, import_predictions
from teachers.train.checkpoint import save_checkpoint
from tests.data.test_argoverse2 import SID as AV2_SID
from tests.data.test_commonroad import tiny_scenario_xml
from tests.faults.killer import ForkingRunner, cli, fast_env, run_once
from tests.faults.test_bad_inputs import replace_column, rewrite_parquet
from tests.faults.test_writer_safety import FUTURE_STEPS, WOMD_FILE, plain_forecasts

#: A name that is not UTF-8: the byte 0xff, as Python decodes it from the file system.
BAD = os.fsdecode(b"bad\xff")
#: How the messages print it (escaped by ``ascii``).
BAD_SHOWN = "bad\\udcff"
SIDS = ["s/0", "s/1"]


def _scenarios(out: Path) -> Path:
    """Two synthetic scenarios of T = 60 in one shard set."""
    scenarios = [straight_road_scenario(sid, num_agents=2, num_steps=20 + FUTURE_STEPS,
                                        future_steps=FUTURE_STEPS, seed=i)
                 for i, sid in enumerate(SIDS)]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"test": 1}, {}, 2))
    return out


def _copy_files(source: Path, target: Path) -> None:
    """A read-only shared folder copied file by file (the copies writable)."""
    target.mkdir(parents=True)
    for path in source.iterdir():
        shutil.copyfile(path, target / path.name)


Setup = Callable[[Path, Path], list[str]]


@dataclass(frozen=True)
class Case:
    """One input that used to escape as a traceback, a silent success or an unnamed error.

    Attributes:
        id: Test id.
        setup: Builds the input in ``tmp`` (given the shared data); returns the arguments.
        error: Expected exception name.
        needles: Fragments the error line must hold (``{tmp}``: the case's directory).
        absent: Paths under ``tmp`` that must not exist afterwards (outputs not written).
        timeout_s: Run as a plain subprocess killed after this long (for inputs that used to
            hang; the forking runner has no timeout); None: the forking runner.
    """

    id: str
    setup: Setup
    error: str
    needles: tuple[str, ...]
    absent: tuple[str, ...] = ()
    timeout_s: float | None = None


# ----------------------------------------------------------------------------- setups


def commonroad_file_named_bad(tmp: Path, shared: Path) -> list[str]:
    path = tmp / f"ZAM_{BAD}-1_1_T-1.xml"
    path.write_text(tiny_scenario_xml("2018b"))
    return ["data", "import", "commonroad", str(path), "--out", str(tmp / "out")]


def commonroad_orientation(text: str) -> Setup:
    """The tiny CommonRoad file with obstacle 10's initial orientation set to ``text``."""
    def setup(tmp: Path, shared: Path) -> list[str]:
        xml = tiny_scenario_xml("2018b")
        start = xml.index("<orientation><exact>", xml.index('<obstacle id="10">'))
        end = xml.index("</orientation>", start)
        path = tmp / "ZAM_Test-1_1_T-1.xml"
        path.write_text(f"{xml[:start]}<orientation><exact>{text}</exact>{xml[end:]}")
        return ["data", "import", "commonroad", str(path), "--out", str(tmp / "out")]
    return setup


def av2_folder_named_bad(tmp: Path, shared: Path) -> list[str]:
    _copy_files(shared / "av2-sample" / AV2_SID, tmp / f"av2{BAD}" / AV2_SID)
    return ["data", "import", "av2", str(tmp / f"av2{BAD}"), "--out", str(tmp / "out")]


def womd_file_named_bad(tmp: Path, shared: Path) -> list[str]:
    shutil.copyfile(shared / "womd-sample" / WOMD_FILE, tmp / f"{BAD}.tfrecord")
    return ["data", "import", "womd", str(tmp / f"{BAD}.tfrecord"), "--out", str(tmp / "out")]


def _set_named_bad(tmp: Path) -> Path:
    """A shard set in a folder named ``S<BAD>`` (written as ``S``: pyarrow writes no other)."""
    return _scenarios(tmp / "S").rename(tmp / f"S{BAD}")


def inspect_set_named_bad(tmp: Path, shared: Path) -> list[str]:
    return ["data", "inspect", str(_set_named_bad(tmp))]


def train_on_set_named_bad(tmp: Path, shared: Path) -> list[str]:
    return ["train", "--train", str(_set_named_bad(tmp)), "--epochs", "1", "--out",
            str(tmp / "run")]


def train_into_folder_named_bad(tmp: Path, shared: Path) -> list[str]:
    return ["train", "--train", str(_scenarios(tmp / "S")), "--epochs", "1", "--out",
            str(tmp / f"run{BAD}")]


def cluster_member_named_bad(tmp: Path, shared: Path) -> list[str]:
    shards = _scenarios(tmp / "S")
    pq.write_table(plain_forecasts(SIDS, FUTURE_STEPS), tmp / "F.parquet")
    for member in ("m", "n"):
        import_predictions(tmp / "F.parquet", ImportFormat.PLAIN, shards, tmp / "P", member)
    (tmp / "P" / "n").rename(tmp / "P" / f"n{BAD}")
    return ["cluster", "--predictions", str(tmp / "P"), "--J", "2", "--out", str(tmp / "T")]


def sample_rate(value: float, command: str = "inspect") -> Setup:
    """A shard whose sample_rate_hz is ``value``, its manifest rewritten to match."""
    def setup(tmp: Path, shared: Path) -> list[str]:
        shards = _scenarios(tmp / "S")
        rewrite_parquet("shard-00000.parquet", lambda t: replace_column(
            t, "sample_rate_hz", pa.array([value] * t.num_rows, pa.float32())))(shards)
        if command == "inspect":
            return ["data", "inspect", str(shards)]
        return ["train", "--train", str(shards), "--epochs", "1", "--out", str(tmp / "run")]
    return setup


def evaluate_nan_weights(tmp: Path, shared: Path) -> list[str]:
    from teachers.models.misc import MISCModel
    from teachers.train.config import train_config_from_dict

    cfg = train_config_from_dict({"model": {"hidden_dim": 8, "num_heads": 2,
                                            "future_steps": FUTURE_STEPS},
                                  "features": {"future_steps": FUTURE_STEPS}})
    weights = MISCModel(cfg.model).state_dict()
    name = sorted(weights)[0]
    weights[name] = torch.full_like(weights[name], math.nan)
    save_checkpoint(tmp / "nan.pt", {"config": cfg.to_dict(), "model": weights})
    return ["evaluate", "--checkpoint", str(tmp / "nan.pt"), "--shards",
            str(_scenarios(tmp / "S")), "--out", str(tmp / "eval")]


def evaluate_huge_feature_buffers(tmp: Path, shared: Path) -> list[str]:
    from teachers.models.misc import MISCModel
    from teachers.train.config import train_config_from_dict

    cfg = train_config_from_dict({"model": {"hidden_dim": 8, "num_heads": 2}})
    config = cfg.to_dict()
    config["features"]["max_agents"] = 10**12  # written by hand: no config would build
    save_checkpoint(tmp / "big.pt", {"config": config, "model": MISCModel(cfg.model).state_dict()})
    return ["evaluate", "--checkpoint", str(tmp / "big.pt"), "--shards",
            str(_scenarios(tmp / "S")), "--out", str(tmp / "eval")]


def evaluate_member_named_bad(tmp: Path, shared: Path) -> list[str]:
    from teachers.models.misc import MISCModel
    from teachers.train.config import train_config_from_dict

    cfg = train_config_from_dict({"model": {"hidden_dim": 8, "num_heads": 2,
                                            "future_steps": FUTURE_STEPS},
                                  "features": {"future_steps": FUTURE_STEPS}})
    member = tmp / "E" / f"m{BAD}"
    member.mkdir(parents=True)
    save_checkpoint(member / "best.pt", {"config": cfg.to_dict(),
                                         "model": MISCModel(cfg.model).state_dict()})
    return ["evaluate", "--ensemble", str(tmp / "E"), "--shards", str(_scenarios(tmp / "S")),
            "--out", str(tmp / "eval")]


def import_unknown_scenario(tmp: Path, shared: Path) -> list[str]:
    rows = plain_forecasts(SIDS, FUTURE_STEPS).to_pylist()
    rows.append(dict(rows[0], scenario_id="zz/9", probability=1.0))  # one mode: another K
    pq.write_table(pa.Table.from_pylist(rows), tmp / "F.parquet")
    return ["predictions", "import", str(tmp / "F.parquet"), "--format", "plain", "--shards",
            str(_scenarios(tmp / "S")), "--out", str(tmp / "P")]


def pipeline_logs_linked_out(tmp: Path, shared: Path) -> list[str]:
    (tmp / "victim").mkdir()
    (tmp / "w").mkdir()
    (tmp / "w" / "logs").symlink_to(tmp / "victim", target_is_directory=True)
    (tmp / "p.yaml").write_text("stages:\n  - {name: a, run: [--version]}\n")
    return ["pipeline", "run", str(tmp / "p.yaml"), "--workdir", str(tmp / "w")]


CASES = [
    # non-UTF-8 names
    Case("utf8-commonroad-file", commonroad_file_named_bad, "InvalidValueError",
         (BAD_SHOWN, "not valid UTF-8", "rename"), ("out",)),
    Case("utf8-av2-folder", av2_folder_named_bad, "InvalidValueError",
         (f"'{{tmp}}/av2{BAD_SHOWN}'", "command-line argument 4", "not valid UTF-8"),
         ("out",)),
    Case("utf8-womd-file", womd_file_named_bad, "InvalidValueError",
         (f"{BAD_SHOWN}.tfrecord", "not valid UTF-8"), ("out",)),
    Case("utf8-inspect-set", inspect_set_named_bad, "InvalidValueError",
         (f"'{{tmp}}/S{BAD_SHOWN}'", "not valid UTF-8")),
    Case("utf8-train-set", train_on_set_named_bad, "InvalidValueError",
         (f"'{{tmp}}/S{BAD_SHOWN}'", "not valid UTF-8"), ("run",)),
    Case("utf8-train-out", train_into_folder_named_bad, "InvalidValueError",
         (f"'{{tmp}}/run{BAD_SHOWN}'", "not valid UTF-8"), (f"run{BAD}",)),
    Case("utf8-member-folder", cluster_member_named_bad, "InvalidValueError",
         (f"'{{tmp}}/P/n{BAD_SHOWN}'", "member folder", "not valid UTF-8"), ("T",)),
    Case("utf8-evaluate-member", evaluate_member_named_bad, "InvalidValueError",
         (f"'{{tmp}}/E/m{BAD_SHOWN}'", "member folder", "not valid UTF-8"), ("eval",)),
    # orientations commonroad-io reduces by 2 pi in a loop: inf never ended, 1e12 ran for hours
    Case("cr-orientation-1e12", commonroad_orientation("999999999999"), "InvalidValueError",
         ("{tmp}/ZAM_Test-1_1_T-1.xml", "obstacle 10 at time step 0", "orientation 1e+12 rad",
          "within +-25.13"), ("out/manifest.json",), timeout_s=120.0),
    Case("cr-orientation-inf", commonroad_orientation("inf"), "InvalidValueError",
         ("{tmp}/ZAM_Test-1_1_T-1.xml", "obstacle 10", "orientation inf rad"),
         ("out/manifest.json",), timeout_s=120.0),
    # sample rates every reader refuses, naming the shard
    Case("sample-rate-zero", sample_rate(0.0), "InvalidValueError",
         ("{tmp}/S/shard-00000.parquet", "scenario s/0", "sample_rate_hz=0.0",
          "expected a finite rate > 0")),
    Case("sample-rate-negative", sample_rate(-10.0), "InvalidValueError",
         ("{tmp}/S/shard-00000.parquet", "sample_rate_hz=-10.0")),
    Case("sample-rate-nan", sample_rate(math.nan), "InvalidValueError",
         ("{tmp}/S/shard-00000.parquet", "sample_rate_hz=nan")),
    Case("sample-rate-inf-train", sample_rate(math.inf, "train"), "InvalidValueError",
         ("{tmp}/S/shard-00000.parquet", "sample_rate_hz=inf"), ("run/best.pt",)),
    # checkpoints, imports, pipelines
    Case("checkpoint-nan-weights", evaluate_nan_weights, "CheckpointError",
         ("{tmp}/nan.pt", "hold NaN or inf", "expected finite weights"), ("eval",)),
    Case("checkpoint-huge-feature-buffers", evaluate_huge_feature_buffers, "CheckpointError",
         ("{tmp}/big.pt", "max_agents x", "at most 1,000,000"), ("eval/metrics.json",)),
    Case("import-unknown-scenario", import_unknown_scenario, "UnknownScenarioError",
         ("{tmp}/F.parquet", "'zz/9'", "not in the scenario shards {tmp}/S"), ("P",)),
    Case("pipeline-logs-link", pipeline_logs_linked_out, "OutputPathError",
         ("{tmp}/w/logs", "symbolic link", "{tmp}/victim"), ("victim/a.log", "w/.pipeline")),
]


@pytest.fixture(scope="module")
def runner() -> ForkingRunner:
    forking = ForkingRunner(fast_env())
    yield forking
    forking.close()


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_case_gives_one_named_error_line(case: Case, runner: ForkingRunner, tmp_path: Path,
                                         shared_data: Path) -> None:
    args = case.setup(tmp_path, shared_data)
    if case.timeout_s is None:
        done = runner.run(args, tmp_path)
    else:  # a subprocess.TimeoutExpired here is the hang this row is about
        done = run_once(cli(*args), tmp_path, fast_env(), timeout_s=case.timeout_s)
    lines = done.stderr.strip().splitlines()
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"error: {case.error}: "), lines[0]
    for needle in case.needles:
        assert needle.format(tmp=tmp_path) in lines[0], (needle.format(tmp=tmp_path), lines[0])
    for name in case.absent:
        assert not (tmp_path / name).exists(), name


def test_table_ids_are_unique() -> None:
    assert len({c.id for c in CASES}) == len(CASES)


#: Real interpreters run, two at a time. Before the fix 9 of 40 such runs aborted (measured
#: 2026-12-24), so all of them exiting cleanly by chance had a probability near 0.78 ** 12,
#: 5 %; this test failed in 2 of 3 runs of the code before the fix.
EXIT_RUNS = 12


def test_an_error_after_a_shard_read_exits_cleanly(tmp_path: Path) -> None:
    shards = _scenarios(tmp_path / "S")
    rewrite_parquet("shard-00000.parquet", lambda t: replace_column(
        t, "sample_rate_hz", pa.array([0.0] * t.num_rows, pa.float32())))(shards)
    # As a user's shell has it: without what the test process's imports put in its
    # environment (polars sets _RJEM_MALLOC_CONF, sklearn and joblib KMP_INIT_AT_FORK), with
    # which the abort did not show in 20 runs.
    env = {k: v for k, v in fast_env().items()
           if k not in ("_RJEM_MALLOC_CONF", "KMP_INIT_AT_FORK")}

    def once(_: int) -> subprocess.CompletedProcess[str]:
        return subprocess.run(cli("data", "inspect", str(shards)), cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300, check=False)

    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(once, range(EXIT_RUNS)))
    outcomes = [(r.returncode, r.stderr.strip().splitlines()) for r in runs]
    for code, lines in outcomes:
        assert code == 1 and len(lines) == 1, outcomes
        assert lines[0].startswith("error: InvalidValueError: "), lines
