"""No writer writes into what it reads (hardening issue, item 1).

Each row runs one command of the real CLI on a copy of a small tree (scenario shards ``S``, a
forecast file ``F``, an imported member ``P/m``, its targets ``TE``, raw WOMD, CommonRoad and
Argoverse 2 inputs) with an output that is, lies inside or holds one of the command's inputs.
Before the check these exited 0 and left an input set unreadable (or wrote targets into the
predictions folder); now each is one :class:`~teachers.errors.OutputPathError` naming both
paths, and every file of the tree keeps its bytes. The ``ok-*`` rows are outputs beside the
inputs (a name sharing a prefix, a sibling file) that must still be written.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.cluster.stage import ClusterConfig, cluster_targets
from teachers.data.formats.shards import ShardSetSpec, write_scenario_shards
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.tools.import_predictions import ImportFormat, import_predictions
from teachers.errors import OutputPathError

#: Future steps of the tree's scenarios: an Argoverse 2 submission's T, so export works.
FUTURE_STEPS = 60
NGSIM_FILE = "USA_US101-1_2_T-1.xml"
WOMD_FILE = "motion_data_one_scenario.tfrecord"
#: The required header options of ``predictions export --womd-submission``.
WOMD_HEADER = ("--account-name", "a@example.org", "--method-name", "m", "--author", "A",
               "--affiliation", "L", "--num-model-parameters", "1M")


def plain_forecasts(scenario_ids: list[str], future_steps: int) -> pa.Table:
    """Two focal-frame modes per scenario (straight on at 8 and 12 m/s), probability 0.5 each."""
    t = np.arange(1, future_steps + 1) * 0.1
    rows = [{"scenario_id": sid, "mode": k, "probability": 0.5,
             "trajectory_x": (speed * t).tolist(), "trajectory_y": [0.0] * future_steps,
             "frame": "focal"}
            for sid in scenario_ids for k, speed in enumerate((8.0, 12.0))]
    return pa.Table.from_pylist(rows)


def build_tree(root: Path, shared_data: Path) -> None:
    """``S``, ``F``, ``P/m``, ``TE`` and raw inputs ``W`` (WOMD), ``N`` (NGSIM), ``A`` (AV2)."""
    scenarios = [straight_road_scenario(f"s/{i}", num_agents=2, num_steps=20 + FUTURE_STEPS,
                                        future_steps=FUTURE_STEPS, speed_mps=8.0 + i, seed=i)
                 for i in range(4)]
    write_scenario_shards(scenarios, root / "S", ShardSetSpec("scenarios", {"test": 1}, {}, 2))
    pq.write_table(plain_forecasts([sc.scenario_id for sc in scenarios], FUTURE_STEPS),
                   root / "F.parquet")
    import_predictions(root / "F.parquet", ImportFormat.PLAIN, root / "S", root / "P", "m")
    cluster_targets(root / "P", root / "TE", ClusterConfig(num_targets=2))
    (root / "E").mkdir()  # an ensemble directory: the check comes before it is read
    # Raw inputs copied file by file: the shared originals are read-only, directories too.
    for name, source in (("W", shared_data / "womd-sample" / WOMD_FILE),
                         ("N", shared_data / "ngsim-commonroad" / NGSIM_FILE)):
        (root / name).mkdir()
        shutil.copyfile(source, root / name / source.name)
    for source in sorted((shared_data / "av2-sample").rglob("*")):
        target = root / "A" / source.relative_to(shared_data / "av2-sample")
        if source.is_dir():
            target.mkdir(parents=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    """The tree, made once; each test copies it."""
    root = tmp_path_factory.mktemp("writers") / "tree"
    root.mkdir()
    build_tree(root, shared_data)
    return root


def tree_digest(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file, ``dir`` or ``link -> target`` of the rest."""
    out: dict[str, str] = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = Path(folder) / name
            key = path.relative_to(root).as_posix()
            if path.is_symlink():
                out[key] = f"link -> {os.readlink(path)}"
            elif path.is_dir():
                out[key] = "dir"
            else:
                out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _link_to_predictions(root: Path) -> None:
    (root / "link").symlink_to(root / "P", target_is_directory=True)


def _network_file(root: Path) -> None:
    (root / "net").mkdir()
    (root / "net" / "own.net.xml").write_text("<net/>")  # refused before it is read


def _member_dir_with_its_file(root: Path) -> None:
    (root / "Q" / "m").mkdir(parents=True)
    shutil.copyfile(root / "F.parquet", root / "Q" / "m" / "F.parquet")


@dataclass(frozen=True)
class Case:
    """One command on the tree.

    Attributes:
        args: The command's arguments; ``{root}`` is the tree's copy.
        refused: The input the message must name (relative to the root); None: must succeed.
        out: The output the message must name (relative to the root).
        prepare: Changes the copy before the command (a link, a folder), or None.
    """

    args: tuple[str, ...]
    refused: str | None
    out: str = ""
    prepare: Callable[[Path], None] | None = None


CASES: dict[str, Case] = {
    # single-file writers: the file is, or lies inside, an input
    "targets-export-onto-its-manifest": Case(
        ("targets", "export", "{root}/TE", "--out", "{root}/TE/manifest.json"), "TE",
        "TE/manifest.json"),
    "targets-export-onto-its-shard": Case(
        ("targets", "export", "{root}/TE", "--out", "{root}/TE/shard-00000.parquet"), "TE",
        "TE/shard-00000.parquet"),
    "targets-export-shard-file-onto-itself": Case(
        ("targets", "export", "{root}/TE/shard-00000.parquet", "--out",
         "{root}/TE/shard-00000.parquet"), "TE/shard-00000.parquet", "TE/shard-00000.parquet"),
    "targets-export-into-scenario-shards": Case(
        ("targets", "export", "{root}/TE", "--shards", "{root}/S", "--out",
         "{root}/S/targets.parquet"), "S", "S/targets.parquet"),
    "targets-export-via-dotdot": Case(
        ("targets", "export", "{root}/TE", "--out", "{root}/S/../TE/manifest.json"), "TE",
        "S/../TE/manifest.json"),
    "predictions-export-onto-its-manifest": Case(
        ("predictions", "export", "{root}/P/m", "--shards", "{root}/S", "--av2-submission",
         "{root}/P/m/manifest.json"), "P/m", "P/m/manifest.json"),
    "predictions-export-onto-a-scenario-shard": Case(
        ("predictions", "export", "{root}/P/m", "--shards", "{root}/S", "--av2-submission",
         "{root}/S/shard-00000.parquet"), "S", "S/shard-00000.parquet"),
    # The header options are all given, so the refusal is the overlap's, not a usage error.
    "predictions-export-womd-onto-its-manifest": Case(
        ("predictions", "export", "{root}/P/m", "--shards", "{root}/S", "--womd-submission",
         "{root}/P/m/manifest.json", *WOMD_HEADER), "P/m", "P/m/manifest.json"),
    "predictions-export-womd-onto-a-scenario-shard": Case(
        ("predictions", "export", "{root}/P/m", "--shards", "{root}/S", "--womd-submission",
         "{root}/S/shard-00000.parquet", *WOMD_HEADER), "S", "S/shard-00000.parquet"),
    "data-plot-onto-a-scenario-shard": Case(
        ("data", "plot", "auto", "--shards", "{root}/S", "--out",
         "{root}/S/shard-00000.parquet"), "S", "S/shard-00000.parquet"),
    "plot-onto-a-target-shard": Case(
        ("plot", "auto", "--shards", "{root}/S", "--targets", "{root}/TE", "--out",
         "{root}/TE/shard-00000.parquet"), "TE", "TE/shard-00000.parquet"),
    "plot-into-a-member": Case(
        ("plot", "auto", "--shards", "{root}/S", "--predictions", "{root}/P", "--out",
         "{root}/P/m/plot.png"), "P", "P/m/plot.png"),
    "evaluate-submission-onto-a-scenario-shard": Case(
        ("evaluate", "--targets", "{root}/TE", "--shards", "{root}/S", "--max-shift", "0",
         "--out", "{root}/eval", "--av2-submission", "{root}/S/shard-00000.parquet"), "S",
        "S/shard-00000.parquet"),
    # shard-set writers: the directory is, lies inside or holds an input
    "cluster-out-is-the-predictions": Case(
        ("cluster", "--predictions", "{root}/P", "--J", "2", "--out", "{root}/P"), "P", "P"),
    "cluster-out-inside-the-predictions": Case(
        ("cluster", "--predictions", "{root}/P", "--J", "2", "--out", "{root}/P/targets"), "P",
        "P/targets"),
    "cluster-out-holds-the-predictions": Case(
        ("cluster", "--predictions", "{root}/P", "--J", "2", "--out", "{root}"), "P", ""),
    "cluster-out-is-a-link-to-the-predictions": Case(
        ("cluster", "--predictions", "{root}/P", "--J", "2", "--out", "{root}/link"), "P",
        "link", _link_to_predictions),
    "predictions-import-into-the-scenario-shards": Case(
        ("predictions", "import", "{root}/F.parquet", "--format", "plain", "--shards",
         "{root}/S", "--out", "{root}/S", "--member-id", "x"), "S", "S/x"),
    "predictions-import-member-dir-holds-the-file": Case(
        ("predictions", "import", "{root}/Q/m/F.parquet", "--format", "plain", "--shards",
         "{root}/S", "--out", "{root}/Q", "--member-id", "m"), "Q/m/F.parquet", "Q/m",
        _member_dir_with_its_file),
    "predict-into-the-scenario-shards": Case(
        ("predict", "--ensemble", "{root}/E", "--shards", "{root}/S", "--backend", "serial",
         "--out", "{root}/S/pred"), "S", "S/pred"),
    "data-import-womd-into-its-input": Case(
        ("data", "import", "womd", "{root}/W", "--out", "{root}/W/shards"), "W", "W/shards"),
    "data-import-womd-out-holds-its-file": Case(
        ("data", "import", "womd", f"{{root}}/W/{WOMD_FILE}", "--out", "{root}/W"),
        f"W/{WOMD_FILE}", "W"),
    "data-import-commonroad-into-its-input": Case(
        ("data", "import", "commonroad", "{root}/N", "--out", "{root}/N/shards"), "N",
        "N/shards"),
    "data-import-av2-out-is-its-input": Case(
        ("data", "import", "av2", "{root}/A", "--out", "{root}/A"), "A", "A"),
    "data-simulate-out-holds-its-network": Case(
        ("data", "simulate", "--seed", "0", "--duration", "20", "--net-file",
         "{root}/net/own.net.xml", "--out", "{root}/net"), "net/own.net.xml", "net",
        _network_file),
    "ablate-subset-into-its-source": Case(
        ("ablate", "subset", "{root}/S", "--count", "1", "--out", "{root}/S/sub"), "S", "S/sub"),
    "ablate-link-members-into-the-predictions": Case(
        ("ablate", "link-members", "--predictions", "{root}/P", "--members", "m", "--out",
         "{root}/P/first1"), "P", "P/first1"),
    # outputs beside the inputs are written as before
    "ok-targets-export-beside": Case(
        ("targets", "export", "{root}/TE", "--shards", "{root}/S", "--out",
         "{root}/TE.parquet"), None),
    "ok-cluster-out-shares-a-prefix": Case(
        ("cluster", "--predictions", "{root}/P", "--J", "2", "--out", "{root}/P-targets"),
        None),
    "ok-data-plot-beside": Case(
        ("data", "plot", "auto", "--shards", "{root}/S", "--out", "{root}/S.png"), None),
}


@pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
def test_writers_refuse_outputs_in_their_inputs(case: Case, tree: Path, tmp_path: Path
                                                ) -> None:
    root = tmp_path / "tree"
    shutil.copytree(tree, root, symlinks=True)
    if case.prepare is not None:
        case.prepare(root)
    before = tree_digest(root)
    args = [arg.replace("{root}", str(root)) for arg in case.args]
    result = CliRunner().invoke(cli, args)
    if case.refused is None:
        assert result.exit_code == 0, result.output + repr(result.exception)
        after = tree_digest(root)
        assert {k: v for k, v in after.items() if k in before} == before
        return
    assert isinstance(result.exception, OutputPathError), (result.exit_code, result.output,
                                                           repr(result.exception))
    message = str(result.exception)
    assert message.startswith(str(root / case.out) if case.out else str(root))
    assert f"{root / case.refused};" in message, message
    assert tree_digest(root) == before
