"""CommonRoad splits that keep a vehicle in one split: hand-built files sharing one vehicle."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.sources.commonroad.adapter import (
    CommonRoadAdapter,
    CommonRoadConfig,
    Grouping,
)
from teachers.data.sources.commonroad.groups import (
    FileAnalysis,
    analyse_files,
    file_groups,
    file_site,
    window_speeds,
)
from teachers.data.sources.overlap import OverlapConfig
from teachers.data.sources.splits import Split

from .test_commonroad import _document, _lanelet, _state

DT_S = 0.1


def _track(steps: int, seed: int) -> np.ndarray:
    """``[steps, 2]`` a vehicle whose speed and heading both wander."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * DT_S
    speed = 9.0 + rng.uniform(1, 3) * np.sin(rng.uniform(0.3, 1.5) * t + rng.uniform(0, 6))
    heading = rng.uniform(-0.3, 0.3) + rng.uniform(0.05, 0.2) * np.sin(rng.uniform(0.2, 0.6) * t)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * (speed * DT_S)[:, None]
    return np.array([rng.uniform(0, 20), rng.uniform(-5, 5)]) + np.cumsum(step, axis=0)


def _moved(xy: np.ndarray, rotation_rad: float, shift: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    return xy @ np.array([[c, s], [-s, c]]) + np.array(shift)


def _vehicle_xml(oid: int, first_step: int, xy: np.ndarray) -> str:
    step_xy = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1]))
    heading = np.arctan2(step_xy[:, 1], step_xy[:, 0])
    speed = np.linalg.norm(step_xy, axis=1) / DT_S
    states = [_state(first_step + k, round(float(x), 6), round(float(y), 6),
                     round(float(h), 6), round(float(v), 6), "initialState" if k == 0 else "state")
              for k, ((x, y), h, v) in enumerate(zip(xy, heading, speed, strict=True))]
    shape = "<shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>"
    return (f'<obstacle id="{oid}"><role>dynamic</role><type>car</type>{shape}{states[0]}'
            f"<trajectory>{''.join(states[1:])}</trajectory></obstacle>")


def _write(path: Path, vehicles: list[tuple[int, int, np.ndarray]]) -> Path:
    body = _lanelet(100, 0.0, x0=-100.0, x1=400.0)
    body += "".join(_vehicle_xml(oid, first, xy) for oid, first, xy in vehicles)
    path.write_text(_document(body, name=path.stem))
    return path


@pytest.fixture()
def shared_files(tmp_path: Path) -> list[Path]:
    """Five files of three sites; Alpha-1 and Beta-2 share one vehicle, Gamma-3 touches one.

    - ``ZAM_Alpha-1``: vehicles 1 (the shared one), 2, 3.
    - ``ZAM_Beta-2``: vehicle 7 is vehicle 1 of Alpha-1, 25 steps later on Beta's clock, in a
      frame rotated by 0.7 rad and shifted by (500, -200) m; vehicle 8 of its own.
    - ``ZAM_Gamma-3``: vehicle 5 is the last 12 steps (1.2 s) of Alpha-1's vehicle 2 (too
      short to prove anything); vehicle 6 of its own.
    - ``ZAM_Alpha-1_2`` (the name group of Alpha-1), ``ZAM_Beta-5``: vehicles of their own.
    """
    shared, other = _track(90, 1), _track(80, 2)
    files = [
        _write(tmp_path / "ZAM_Alpha-1_1_T-1.xml", [(1, 0, shared), (2, 0, other),
                                                     (3, 5, _track(70, 3))]),
        _write(tmp_path / "ZAM_Beta-2_1_T-1.xml", [(7, 25, _moved(shared, 0.7, (500, -200))),
                                                    (8, 0, _track(100, 4))]),
        _write(tmp_path / "ZAM_Gamma-3_1_T-1.xml", [(5, 0, other[-12:] + 1.0),
                                                     (6, 0, _track(90, 5))]),
        _write(tmp_path / "ZAM_Alpha-1_2_T-1.xml", [(1, 0, _track(90, 6))]),
        _write(tmp_path / "ZAM_Beta-5_1_T-1.xml", [(1, 0, _track(90, 7))]),
    ]
    return sorted(files)


def _analysis(files: list[Path]):  # type: ignore[no-untyped-def]
    return analyse_files(files, time_step_s=0.0, sample_rate_hz=10.0, focal_types=("vehicle",),
                         window_steps=50, stride_steps=10, history_steps=20,
                         overlap=OverlapConfig(),
                         use_cache=False)


@pytest.mark.parametrize(("name", "site"), [
    ("USA_US101-22_1_T-1.xml", "USA_US101"), ("DEU_Munich-1_114_T-1.xml", "DEU_Munich"),
    ("odd.xml", "odd"), ("USA_Lanker-2_17_T-1.xml", "USA_Lanker"),
])
def test_file_site(name: str, site: str) -> None:
    assert file_site(Path(name)) == site


def test_one_shared_vehicle_under_a_new_id_joins_two_files(shared_files: list[Path]) -> None:
    analysis = _analysis(shared_files)
    names = [p.name for p in shared_files]
    assert [(names[s.file_a], names[s.file_b], s.lag_steps) for s in analysis.shared] == \
        [("ZAM_Alpha-1_1_T-1.xml", "ZAM_Beta-2_1_T-1.xml", 25)]
    assert analysis.shared[0].rotation_rad == pytest.approx(0.7, abs=1e-4)
    components = file_groups(shared_files, analysis, 0.2, 0.2, 0).components
    joined = [c for c in components if len(c.files) > 1]
    assert [(c.groups, c.shared_tracks) for c in joined] == \
        [(("ZAM_Alpha-1", "ZAM_Beta-2"), 1)]
    # Gamma-3 touched Alpha-1 for 1.2 s only: it stays on its own.
    assert ("ZAM_Gamma-3",) in [c.groups for c in components]
    # Alpha-1_2 shares no vehicle: its own group, unless name groups are joined too.
    assert ("ZAM_Alpha-1_2_T-1.xml",) in [c.files for c in components]
    by_name = file_groups(shared_files, analysis, 0.2, 0.2, 0, by_name=True).components
    assert ("ZAM_Alpha-1_1_T-1.xml", "ZAM_Alpha-1_2_T-1.xml", "ZAM_Beta-2_1_T-1.xml") in \
        [c.files for c in by_name]


@pytest.mark.parametrize("seed", range(6))
def test_the_shared_vehicle_stays_in_one_split(shared_files: list[Path], seed: int,
                                               tmp_path: Path) -> None:
    splits = {}
    for split in (Split.TRAIN, Split.VAL, Split.TEST):
        cfg = CommonRoadConfig(split=split, val_fraction=0.3, test_fraction=0.3,
                               split_seed=seed)
        try:
            adapter = CommonRoadAdapter(shared_files, cfg)
        except Exception as err:  # a split may be empty for some seeds: that is not a leak
            assert "none in split" in str(err)
            continue
        for path in adapter.input_files():
            splits[path.name] = split
    assert splits.get("ZAM_Alpha-1_1_T-1.xml") == splits.get("ZAM_Beta-2_1_T-1.xml")


def test_name_grouping_keeps_the_earlier_split(shared_files: list[Path]) -> None:
    cfg = CommonRoadConfig(split=Split.TRAIN, val_fraction=0.4, split_seed=3,
                           grouping=Grouping.NAME)
    adapter = CommonRoadAdapter(shared_files, cfg)
    assert adapter.components == []
    assert "components" not in adapter.config() and "grouping" not in adapter.config()


def test_import_records_the_components_and_prints_the_makeup(shared_files: list[Path],
                                                             tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch
                                                             ) -> None:
    monkeypatch.setenv("TEACHERS_CACHE_DIR", str(tmp_path / "cache"))
    outputs = {}
    for split in ("train", "val", "test"):
        out = tmp_path / split
        args = ["data", "import", "commonroad", *map(str, shared_files), "--split", split,
                "--val-fraction", "0.2", "--test-fraction", "0.2", "--history-steps", "20",
                "--future-steps", "30", "--extra-steps", "0", "--out", str(out)]
        result = CliRunner().invoke(cli, args)
        if result.exit_code != 0:  # a split this small may be empty: named, not a leak
            assert "none in split" in result.output + str(result.exception)
            continue
        outputs[split] = json.loads((out / "manifest.json").read_text())
        assert f"split {split}:" in result.output and "median focal speed" in result.output
    # the analysis was made once and read back by the later imports
    assert len(list((tmp_path / "cache").glob("commonroad-groups-*.json"))) == 1
    configs = [m["config"] for m in outputs.values()]
    assert configs and all(c["grouping"] == "vehicles" for c in configs)
    assert all(c["components"] == configs[0]["components"] for c in configs)
    assert configs[0]["components"][0]["files"] == ["ZAM_Alpha-1_1_T-1.xml",
                                                      "ZAM_Beta-2_1_T-1.xml"]
    assert configs[0]["components"][0]["shared_tracks"] == 1


def _import_splits(files: list[Path], root: Path, grouping: str, seed: int
                   ) -> dict[str, Path] | None:
    out = {}
    for split in ("train", "val", "test"):
        out[split] = root / f"{grouping}-{seed}-{split}"
        args = ["data", "import", "commonroad", *map(str, files), "--split", split,
                "--grouping", grouping, "--split-seed", str(seed), "--val-fraction", "0.25",
                "--test-fraction", "0.25", "--history-steps", "20", "--future-steps", "30",
                "--extra-steps", "0", "--out", str(out[split])]
        if CliRunner().invoke(cli, args).exit_code != 0:
            return None
    return out


def test_the_independent_check_finds_the_name_split_leak_and_not_the_vehicle_split(
        shared_files: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setenv("TEACHERS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "bench"))
    check = __import__("check_split_leaks")
    # One site, so the vehicle split can fill train, val and test from these few files.
    (tmp_path / "one-site").mkdir()
    names = {"ZAM_Alpha-1_1": "ZAM_Site-1_1", "ZAM_Beta-2_1": "ZAM_Site-2_1",
             "ZAM_Gamma-3_1": "ZAM_Site-3_1", "ZAM_Alpha-1_2": "ZAM_Site-1_2",
             "ZAM_Beta-5_1": "ZAM_Site-5_1"}
    files = []
    for path in shared_files:
        stem = path.stem.rsplit("_", 1)[0]
        files.append(tmp_path / "one-site" / f"{names[stem]}_T-1.xml")
        files[-1].write_text(path.read_text())
    shared_files = sorted(files)
    leaked = clean = None
    for seed in range(20):
        sets = _import_splits(shared_files, tmp_path, "name", seed)
        if sets is None:
            continue
        rc = check.main(["--train", str(sets["train"]), "--val", str(sets["val"]), "--test",
                         str(sets["test"])])
        if rc == 1:
            leaked = seed
            break
    assert leaked is not None, "no seed put the shared vehicle into two splits by name"
    for seed in range(20):
        sets = _import_splits(shared_files, tmp_path, "vehicles", seed)
        if sets is not None:
            clean = check.main(["--train", str(sets["train"]), "--val", str(sets["val"]),
                                "--test", str(sets["test"])])
            break
    assert clean == 0
    sys.modules.pop("check_split_leaks", None)


@pytest.mark.parametrize(("xy", "starts", "history", "expected"), [
    # 1 m per 0.1 s step along x: 10 m/s at every window
    ([[float(i), 0.0] for i in range(10)], [0, 3], 4, [10.0, 10.0]),
    # stopped, then 0.5 m per step: the speed is read at step start + M - 1 only
    ([[0.0, 0.0]] * 4 + [[0.5 * i, 0.0] for i in range(1, 7)], [0, 2], 4, [0.0, 5.0]),
    ([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]], [0], 2, [50.0]),  # 5 m diagonal step
])
def test_window_speeds(xy: list[list[float]], starts: list[int], history: int,
                       expected: list[float]) -> None:
    got = window_speeds(np.array(xy), np.array(starts), history, 0.1)
    assert got == pytest.approx(expected)


def test_analysis_records_a_speed_per_window(shared_files: list[Path]) -> None:
    analysis = _analysis(shared_files)
    assert [len(v) for v in analysis.speeds_mps] == list(analysis.windows)
    assert all(6.0 < v < 12.5 for per_file in analysis.speeds_mps for v in per_file)
    again = FileAnalysis.from_json(analysis.to_json(), "here")
    assert again == analysis
