"""Output paths, manifests and file modes (issue 15, items 2, 3, 7 and 8): each case
reproduces what used to be a traceback, a silent escape or a wrong mode."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.data.formats.shards import (
    MANIFEST_NAME,
    PARTIAL_NAME,
    ShardSetSpec,
    iter_scenarios,
    load_scenarios,
    read_manifest,
    write_scenario_shards,
)
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.errors import InputFormatError, OutputPathError

SPEC = ShardSetSpec("scenarios", {"test": 1}, {}, 2)


def _scenarios(count: int = 5) -> list:
    return [straight_road_scenario(f"s/{i}", num_agents=2, speed_mps=5.0 + i, heading_rad=0.0,
                                   seed=i) for i in range(count)]


def _cli(args: list[str]) -> object:
    from teachers.cli.main import cli

    return CliRunner().invoke(cli, args)


# -- item 2: tracebacks instead of errors --------------------------------------------------------

def test_out_below_a_regular_file(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match="regular file|not a directory"):
        write_scenario_shards(_scenarios(), blocker / "out", SPEC)
    with pytest.raises(OutputPathError, match="regular file"):
        write_scenario_shards(_scenarios(), blocker, SPEC)


def test_out_on_a_path_that_cannot_be_created() -> None:
    with pytest.raises(OutputPathError, match="cannot create"):
        write_scenario_shards(_scenarios(), Path("/proc/self/teachers-out"), SPEC)


def test_cli_out_below_a_file_is_one_named_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _cli(["data", "simulate", "--seed", "0", "--duration", "20",
                   "--out", str(blocker / "sim")])
    assert isinstance(getattr(result, "exception", None), OutputPathError)


def test_truncated_manifest_in_out_is_named_and_overwrite_replaces_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write_scenario_shards(_scenarios(), out, SPEC)
    text = (out / MANIFEST_NAME).read_text()
    (out / MANIFEST_NAME).write_text(text[: len(text) // 2])
    with pytest.raises(InputFormatError, match="manifest.json: manifest is not valid JSON"):
        write_scenario_shards(_scenarios(), out, SPEC)
    write_scenario_shards(_scenarios(), out, SPEC, overwrite=True)
    assert len(load_scenarios(out)) == 5


def test_manifest_without_shards_key_given_to_inspect(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write_scenario_shards(_scenarios(), out, SPEC)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    del manifest["shards"]
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    result = _cli(["data", "inspect", str(out)])
    exc = getattr(result, "exception", None)
    assert isinstance(exc, InputFormatError) and "no 'shards' list" in str(exc)


# -- item 3: manifests trusted too far ----------------------------------------------------------

@pytest.mark.parametrize("name", ["../other/x.parquet", "/etc/passwd", "sub/shard.parquet",
                                  "..", ""])
def test_manifest_names_outside_the_set_are_refused(tmp_path: Path, name: str) -> None:
    out = tmp_path / "out"
    write_scenario_shards(_scenarios(), out, SPEC)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    manifest["shards"][0]["name"] = name
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(InputFormatError, match="plain file name inside the shard set"):
        read_manifest(out)


def test_row_counts_are_checked_against_the_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write_scenario_shards(_scenarios(), out, SPEC)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    manifest["shards"][0]["num_rows"] = 3  # the file holds 2
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(InputFormatError, match="holds 2 rows"):
        list(iter_scenarios(out))
    manifest["shards"][0]["num_rows"] = "2"
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(InputFormatError, match="num_rows='2'"):
        read_manifest(out)


# -- item 7: file modes follow the umask --------------------------------------------------------

@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_shards_get_the_umask_mode(tmp_path: Path, umask: int, mode: int) -> None:
    old = os.umask(umask)
    try:
        write_scenario_shards(_scenarios(), tmp_path / "out", SPEC)
    finally:
        os.umask(old)
    files = sorted((tmp_path / "out").iterdir())
    assert files and all(stat.S_IMODE(p.stat().st_mode) == mode for p in files)


# -- item 8: hidden temporary files of a killed writer -------------------------------------------

def test_stale_temp_files_are_removed_by_the_next_run(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    left = [out / ".shard-00001.parquet.k1l2.tmp", out / ".manifest.json.x9.tmp"]
    for path in left:
        path.write_bytes(b"partial")
    keep = out / ".hidden-but-not-ours"
    keep.write_text("x")
    write_scenario_shards(_scenarios(), out, SPEC)
    assert not any(p.exists() for p in left)
    assert keep.exists()
    assert len(load_scenarios(out)) == 5


# -- item 6: a resumed import given the same input under another spelling --------------------

def test_resume_with_another_spelling_records_one_source_file(tmp_path: Path,
                                                              ngsim_dir: Path) -> None:
    from teachers.data.sources.base import convert
    from teachers.data.sources.commonroad.adapter import CommonRoadAdapter

    name = "USA_US101-22_1_T-1.xml"
    absolute = (ngsim_dir / name).resolve()
    relative = Path(os.path.relpath(absolute))
    out = tmp_path / "out"
    convert(CommonRoadAdapter([absolute]), out, shard_size=50)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    # As if killed before the last shard: its partial manifest is there, not the final one.
    (out / manifest["shards"][-1]["name"]).unlink()
    (out / MANIFEST_NAME).rename(out / PARTIAL_NAME)
    convert(CommonRoadAdapter([relative]), out, shard_size=50)
    assert {sc.source_file for sc in iter_scenarios(out)} == {str(absolute)}


@pytest.mark.parametrize(("manifest_text", "fragment"), [
    ("[" * 200_000 + "]" * 200_000, "nests too deeply"),
    ('{"shards": [], "shard_size": NaN}', "shard_size=nan"),
    ('{"shards": [], "shard_size": 0}', "shard_size=0"),
    ('{"shards": [], "shard_size": "1000"}', "shard_size='1000'"),
], ids=["nested-200k-deep", "shard-size-nan", "shard-size-zero", "shard-size-string"])
def test_malformed_manifests_are_one_named_error(tmp_path: Path, manifest_text: str,
                                                 fragment: str) -> None:
    (tmp_path / "set").mkdir()
    (tmp_path / "set" / MANIFEST_NAME).write_text(manifest_text)
    with pytest.raises(InputFormatError) as info:
        read_manifest(tmp_path / "set")
    assert str(tmp_path / "set" / MANIFEST_NAME) in str(info.value)
    assert fragment in str(info.value), str(info.value)


def test_a_manifest_without_shard_size_is_named_where_it_is_needed() -> None:
    from teachers.data.formats.shards import shard_size_of

    with pytest.raises(InputFormatError, match="scenario set: manifest has shard_size=None"):
        shard_size_of({"shards": []}, "scenario set")
    assert shard_size_of({"shard_size": 7}, "x") == 7
