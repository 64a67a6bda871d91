"""CommonRoad adapter: real NGSIM files (2018b), hand-made 2018b/2020a files, bad inputs, CLI."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from teachers.data.formats.shards import load_scenarios
from teachers.data.geometry import resample_polyline
from teachers.data.sources.base import convert
from teachers.data.sources.commonroad.adapter import (
    CommonRoadAdapter,
    CommonRoadConfig,
    Grouping,
    assign_groups,
    file_windows,
)
from teachers.data.sources.commonroad.groups import file_group, window_starts
from teachers.data.sources.commonroad.reader import read_commonroad_file
from teachers.data.sources.splits import Split
from teachers.data.view.lanes import polyline_distances_m
from teachers.errors import (
    ConfigError,
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingElementError,
    TrackTooShortError,
    UnsupportedVersionError,
)

from .causal import assert_future_does_not_leak

# Small real files: 2 and 6 windows, and the one set-based (occupancy, no trajectory) file.
REAL_SMALL = ("USA_US101-1_2_T-1.xml", "USA_Peach-4_6_T-1.xml")
REAL_SET_BASED = "USA_US101-1_1_S-1.xml"


# ----------------------------------------------------------------------------- XML builders


def _points(xy: list[tuple[float, float]]) -> str:
    return "".join(f"<point><x>{x}</x><y>{y}</y></point>" for x, y in xy)


def _lanelet(lid: int, y0: float, x0: float = 0.0, x1: float = 200.0, succ: tuple = (),
             pred: tuple = (), left: int | None = None, right: int | None = None,
             left_dir: str = "same", lanelet_type: str | None = None,
             right_points: int = 3) -> str:
    left_xy = [(x, y0 + 3.5) for x in np.linspace(x0, x1, 3).tolist()]
    right_xy = [(x, y0) for x in np.linspace(x0, x1, right_points).tolist()]
    refs = "".join(f'<predecessor ref="{r}"/>' for r in pred)
    refs += "".join(f'<successor ref="{r}"/>' for r in succ)
    if left is not None:
        refs += f'<adjacentLeft ref="{left}" drivingDir="{left_dir}"/>'
    if right is not None:
        refs += f'<adjacentRight ref="{right}" drivingDir="same"/>'
    kind = f"<laneletType>{lanelet_type}</laneletType>" if lanelet_type else ""
    return (f'<lanelet id="{lid}"><leftBound>{_points(left_xy)}</leftBound>'
            f"<rightBound>{_points(right_xy)}</rightBound>{refs}{kind}</lanelet>")


def _state(step: int, x: float, y: float, heading: float, speed: float, tag: str) -> str:
    return (f"<{tag}><position><point><x>{x}</x><y>{y}</y></point></position>"
            f"<orientation><exact>{heading}</exact></orientation>"
            f"<time><exact>{step}</exact></time>"
            f"<velocity><exact>{speed}</exact></velocity>"
            f"<acceleration><exact>0.0</exact></acceleration></{tag}>")


def _obstacle(oid: int, steps: list[int], version: str, kind: str = "car", y: float = 1.75,
              speed: float = 10.0, heading: float = 0.0) -> str:
    def at(step: int) -> tuple[float, float]:
        along = step * speed * 0.1
        return (round(along * np.cos(heading), 4), round(y + along * np.sin(heading), 4))

    first, rest = steps[0], steps[1:]
    init = _state(first, *at(first), heading, speed, "initialState")
    traj = "".join(_state(s, *at(s), heading, speed, "state") for s in rest)
    traj = f"<trajectory>{traj}</trajectory>" if rest else ""
    shape = "<shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>"
    if version == "2018b":
        return (f'<obstacle id="{oid}"><role>dynamic</role><type>{kind}</type>{shape}'
                f"{init}{traj}</obstacle>")
    return f'<dynamicObstacle id="{oid}"><type>{kind}</type>{shape}{init}{traj}</dynamicObstacle>'


def _document(body: str, version: str = "2018b", name: str = "ZAM_Test-1_1_T-1") -> str:
    tags = ("<scenarioTags><highway/></scenarioTags><location><geoNameId>-999</geoNameId>"
            "<gpsLatitude>999</gpsLatitude><gpsLongitude>999</gpsLongitude></location>"
            if version == "2020a" else "")
    head = ' tags="highway"' if version == "2018b" else ""
    return (f'<?xml version="1.0" encoding="utf-8"?>\n<commonRoad timeStepSize="0.1" '
            f'commonRoadVersion="{version}" author="t" affiliation="t" source="t"{head} '
            f'benchmarkID="{name}" date="2026-01-01">{tags}{body}</commonRoad>\n')


def tiny_scenario_xml(version: str = "2018b") -> str:
    """Four lanelets and four obstacles whose windows are counted by hand below.

    Lanelets: 1 (y 0..3.5, x 0..200) with successor 3 (x 200..400) and left neighbour 2
    (same direction), 2 with right neighbour 1 and an opposite-direction left neighbour 4.
    Obstacles (W = 20 + 30 + 5 = 55, stride 10):
      10 car, steps 0..74          -> one run of 75: starts 0, 10, 20
      11 car, steps 0..29, 35..99  -> runs of 30 (none) and 65: starts 35, 45
      12 pedestrian, steps 0..99   -> never focal
      13 truck, steps 0..53        -> 54 steps, no window
    """
    lanes = (_lanelet(1, 0.0, succ=(3,), left=2, lanelet_type="urban" if version == "2020a"
                      else None)
             + _lanelet(2, 3.5, left=4, left_dir="opposite", right=1)
             + _lanelet(3, 0.0, 200.0, 400.0, pred=(1,),
                        lanelet_type="intersection" if version == "2020a" else None)
             + _lanelet(4, 7.0, x0=200.0, x1=0.0, left=2, left_dir="opposite"))
    obstacles = (_obstacle(10, list(range(75)), version)
                 + _obstacle(11, [*range(30), *range(35, 100)], version, y=5.25)
                 + _obstacle(12, list(range(100)), version, kind="pedestrian", y=-2.0,
                             speed=1.0)
                 + _obstacle(13, list(range(54)), version, kind="truck", y=1.75, speed=8.0))
    return _document(lanes + obstacles, version)


@pytest.fixture()
def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "ZAM_Test-1_1_T-1.xml"
    path.write_text(tiny_scenario_xml("2018b"))
    return path


# ----------------------------------------------------------------------------- pure helpers


@pytest.mark.parametrize(
    ("valid", "window", "stride", "expected"),
    [
        ([1] * 10, 10, 3, [0]),
        ([1] * 13, 10, 3, [0, 3]),
        ([1] * 9, 10, 1, []),
        ([0, 1, 1, 1, 0, 1, 1, 1, 1], 3, 1, [1, 5, 6]),
        ([1, 1, 0, 1, 1], 3, 1, []),
        ([0] * 4, 1, 1, []),
    ],
    ids=["exact-fit", "two-with-stride", "too-short", "two-runs", "gap-breaks-window", "none"],
)
def test_window_starts(valid: list[int], window: int, stride: int, expected: list[int]) -> None:
    got = window_starts(np.array(valid, bool), window, stride)
    assert got.tolist() == expected


@given(st.lists(st.booleans(), max_size=80), st.integers(1, 20), st.integers(1, 7))
def test_window_starts_every_window_is_fully_valid(valid: list[bool], window: int,
                                                   stride: int) -> None:
    mask = np.array(valid, bool)
    for start in window_starts(mask, window, stride).tolist():
        assert mask[start:start + window].all() and start + window <= len(mask)


@pytest.mark.parametrize(
    ("name", "group"),
    [("USA_US101-22_1_T-1.xml", "USA_US101-22"), ("USA_Lanker-2_17_T-1.xml", "USA_Lanker-2"),
     ("DEU_Munich-1_114_T-1.xml", "DEU_Munich-1"), ("odd.xml", "odd")],
    ids=["us101", "lanker", "2020a-style", "no-underscore"],
)
def test_file_group(name: str, group: str) -> None:
    assert file_group(Path(name)) == group


def test_polyline_distances_and_resample() -> None:
    # Two polylines back to back; the pair (20, 5) -> (50, 50) joining them is no segment.
    points = np.array([[0, 0], [10, 0], [20, 5], [50, 50], [60, 50]], float)
    dist = polyline_distances_m(points, np.array([0, 3, 5]), np.array([5.0, 3.0]))
    np.testing.assert_allclose(dist, [3.0, np.hypot(45, 47)])
    dist = polyline_distances_m(points, np.array([0, 3, 5]), np.array([35.0, 27.0]))
    assert dist[0] > 20 and dist[1] > 20
    line = resample_polyline(np.array([[0.0, 0.0], [10.0, 0.0]]), 5)
    np.testing.assert_allclose(line[:, 0], [0, 2.5, 5, 7.5, 10])


def test_group_split_of_real_files_never_shares_a_group(ngsim_dir: Path) -> None:
    files = sorted(ngsim_dir.glob("*.xml"))
    assert len(files) == 137
    groups = assign_groups((file_group(p) for p in files), 0.2, seed=0)
    train = {file_group(p) for p in files if groups[file_group(p)] is Split.TRAIN}
    val = {file_group(p) for p in files if groups[file_group(p)] is Split.VAL}
    assert train and val and not train & val and len(train | val) == len(groups)
    # Deterministic, and independent of the order the groups arrive in.
    assert assign_groups(reversed([file_group(p) for p in files]), 0.2, 0) == groups
    assert assign_groups(groups, 0.2, 1) != groups
    by_name = Grouping.NAME  # the name-group split; tests/data/test_commonroad_groups.py: vehicles
    adapters = {s: CommonRoadAdapter([ngsim_dir], CommonRoadConfig(split=s, grouping=by_name))
                for s in Split if s is not Split.TEST}
    with pytest.raises(EmptyInputError, match="none in split test"):
        CommonRoadAdapter([ngsim_dir], CommonRoadConfig(split=Split.TEST, grouping=by_name))
    train_files = set(adapters[Split.TRAIN].input_files())
    val_files = set(adapters[Split.VAL].input_files())
    assert not train_files & val_files
    assert train_files | val_files == set(adapters[Split.ALL].input_files())
    assert {file_group(p) for p in train_files}.isdisjoint({file_group(p) for p in val_files})
    assert adapters[Split.TRAIN].config() != adapters[Split.VAL].config()
    assert adapters[Split.TRAIN].config()["val_groups"] == sorted(val)


def test_three_way_split_of_real_files(ngsim_dir: Path) -> None:
    files = sorted(ngsim_dir.glob("*.xml"))
    two = assign_groups((file_group(p) for p in files), 0.2, seed=0)
    three = assign_groups((file_group(p) for p in files), 0.2, seed=0, test_fraction=0.2)
    counts = {s: sum(v is s for v in three.values()) for s in Split}
    assert counts == {Split.ALL: 0, Split.TRAIN: 23, Split.VAL: 8, Split.TEST: 8}  # 39 groups
    # the validation groups do not move when a test split is carved out of train
    assert {g for g, s in three.items() if s is Split.VAL} == \
        {g for g, s in two.items() if s is Split.VAL}
    adapters = {s: CommonRoadAdapter([ngsim_dir], CommonRoadConfig(
        split=s, test_fraction=0.2, grouping=Grouping.NAME))
                for s in (Split.TRAIN, Split.VAL, Split.TEST)}
    file_sets = [set(a.input_files()) for a in adapters.values()]
    groups_of = [{file_group(p) for p in f} for f in file_sets]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not file_sets[i] & file_sets[j] and not groups_of[i] & groups_of[j]
    assert set().union(*file_sets) == set(files)
    cfg = adapters[Split.TEST].config()
    assert cfg["test_groups"] == sorted(groups_of[2]) and cfg["test_fraction"] == 0.2
    # without a test split the config (and so the manifest) is what it was before
    assert "test_groups" not in CommonRoadAdapter([ngsim_dir], CommonRoadConfig(
        split=Split.VAL, grouping=Grouping.NAME)).config()


@pytest.mark.parametrize(("groups", "val", "test", "expected"), [
    (10, 0.2, 0.2, (6, 2, 2)),
    (10, 0.2, 0.0, (8, 2, 0)),
    (3, 0.2, 0.2, (1, 1, 1)),    # each non-empty fraction gets a group, train keeps one
    (2, 0.2, 0.2, (1, 1, 0)),    # too few groups for a test split
    (5, 0.0, 0.4, (3, 0, 2)),
    (4, 0.5, 0.5, (1, 2, 1)),    # train keeps a group
])
def test_assign_groups_counts(groups: int, val: float, test: float,
                              expected: tuple[int, int, int]) -> None:
    split = assign_groups([f"g{i}" for i in range(groups)], val, 0, test_fraction=test)
    assert tuple(sum(s is want for s in split.values())
                 for want in (Split.TRAIN, Split.VAL, Split.TEST)) == expected


def test_test_fraction_is_checked() -> None:
    with pytest.raises(ConfigError, match="test_fraction"):
        CommonRoadConfig(val_fraction=0.5, test_fraction=0.6)


@given(st.sets(st.text("ab_-1", min_size=1, max_size=6), max_size=12), st.floats(0, 1),
       st.integers(0, 5))
def test_assign_groups_properties(groups: set[str], fraction: float, seed: int) -> None:
    split = assign_groups(groups, fraction, seed)
    assert set(split) == groups
    num_val = sum(s is Split.VAL for s in split.values())
    if len(groups) >= 2 and 0 < fraction < 1:
        assert 1 <= num_val <= len(groups) - 1
    assert assign_groups(sorted(groups, reverse=True), fraction, seed) == split


# ----------------------------------------------------------------------------- hand-made files


def test_tiny_file_windows_hand_counted(tiny_file: Path) -> None:
    record = read_commonroad_file(tiny_file)
    assert record.obstacle_ids.tolist() == [10, 11, 12, 13]
    assert record.object_types == ["vehicle", "vehicle", "pedestrian", "truck"]
    scenarios = file_windows(record, CommonRoadConfig())
    assert [sc.scenario_id for sc in scenarios] == [
        "ZAM_Test-1_1_T-1/10/0", "ZAM_Test-1_1_T-1/10/10", "ZAM_Test-1_1_T-1/10/20",
        "ZAM_Test-1_1_T-1/11/35", "ZAM_Test-1_1_T-1/11/45"]
    by_id = {sc.scenario_id: sc for sc in scenarios}
    sc = by_id["ZAM_Test-1_1_T-1/10/20"]
    # History steps 20..39: 11 is seen at 20..29, 12 throughout, 13 until 53.
    assert sc.track_ids == ["10", "11", "12", "13"] and sc.focal_index == 0
    assert sc.num_steps == 55 and sc.history_steps == 20 and sc.future_steps == 30
    assert sc.valid[0].all()
    assert sc.valid[1].tolist() == [True] * 10 + [False] * 5 + [True] * 40
    assert sc.valid[3].tolist() == [True] * 34 + [False] * 21
    np.testing.assert_allclose(sc.xy_m[0, :, 0], np.arange(20, 75) * 1.0)
    np.testing.assert_allclose(sc.velocity_mps[0], [[10.0, 0.0]] * 55)
    assert np.all(sc.xy_m[~sc.valid] == 0)
    assert sc.source_ids == {"file": tiny_file.name, "obstacle_id": 10, "start_step": 20,
                             "group": "ZAM_Test-1", "benchmark_id": "ZAM_Test-1_1_T-1",
                             "commonroad_version": "2018b"}
    # Focal at x = 39 m: lanelets 1, 2, 4 are within 80 m, lanelet 3 starts 161 m away.
    lanes = sc.lanes
    assert lanes.lane_ids.tolist() == [1, 2, 4]
    assert [s.tolist() for s in lanes.successors] == [[], [], []]  # 1 -> 3 pruned
    assert lanes.left_neighbor.tolist() == [2, -1, -1]  # 2 -> 4 is opposite direction
    assert lanes.right_neighbor.tolist() == [-1, 1, -1]
    np.testing.assert_allclose(lanes.centerlines_m[0], [[0, 1.75], [100, 1.75], [200, 1.75]])
    assert not lanes.is_intersection.any()  # 2018b has no lanelet types
    late = by_id["ZAM_Test-1_1_T-1/11/45"]
    assert late.track_ids == ["11", "10", "12", "13"]
    # The last window of 11 has its focal at x = 64 m: 136 m from lanelet 3.
    wide = file_windows(record, CommonRoadConfig(lane_radius_m=140.0))[-1].lanes
    assert wide.lane_ids.tolist() == [1, 2, 3, 4]
    assert [s.tolist() for s in wide.successors] == [[3], [], [], []]
    assert [p.tolist() for p in wide.predecessors] == [[], [], [1], []]


def test_window_parameters_change_counts(tiny_file: Path) -> None:
    record = read_commonroad_file(tiny_file)
    config = CommonRoadConfig(history_steps=10, future_steps=10, extra_steps=0, stride_steps=25)
    # W = 20: 10 (75 steps) -> 0, 25, 50; 11 (30 + 65) -> 0; 35, 60; 13 (54) -> 0, 25.
    starts = [(sc.focal_track_id, sc.source_ids["start_step"])
              for sc in file_windows(record, config)]
    assert starts == [("10", 0), ("10", 25), ("10", 50), ("11", 0), ("11", 35), ("11", 60),
                      ("13", 0), ("13", 25)]


def test_unequal_bounds_are_resampled(tmp_path: Path) -> None:
    body = (_lanelet(1, 0.0, right_points=5) + _obstacle(10, list(range(60)), "2018b"))
    path = tmp_path / "ZAM_Bounds-1_1_T-1.xml"
    path.write_text(_document(body))
    line = read_commonroad_file(path).lanes.lane_map().centerlines_m[0]
    assert line.shape == (5, 2)
    np.testing.assert_allclose(line, np.stack([np.linspace(0, 200, 5), np.full(5, 1.75)], 1))


def test_2020a_hand_written(tmp_path: Path) -> None:
    path = tmp_path / "ZAM_Test-1_1_T-1.xml"
    path.write_text(tiny_scenario_xml("2020a"))
    record = read_commonroad_file(path)
    assert record.version == "2020a"
    scenarios = file_windows(record, CommonRoadConfig())
    assert len(scenarios) == 5
    lanes = read_commonroad_file(path).lanes.lane_map()
    assert lanes.is_intersection.tolist() == [False, False, True, False]
    twin = tmp_path / "b" / path.name
    twin.parent.mkdir()
    twin.write_text(tiny_scenario_xml("2018b"))
    old = file_windows(read_commonroad_file(twin), CommonRoadConfig())
    for new_sc, old_sc in zip(scenarios, old, strict=True):
        assert new_sc.scenario_id == old_sc.scenario_id
        np.testing.assert_array_equal(new_sc.xy_m, old_sc.xy_m)
        np.testing.assert_array_equal(new_sc.valid, old_sc.valid)


def test_2020a_written_by_commonroad_io(tmp_path: Path) -> None:
    # The XML writer itself: commonroad.common.file_writer also imports the protobuf writer,
    # whose generated code needs protobuf <= 3.20.
    from commonroad.common.common_lanelet import LaneletType
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
    from commonroad.common.writer.file_writer_xml import XMLFileWriter
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario, ScenarioID
    from commonroad.scenario.state import InitialState, KSState
    from commonroad.scenario.trajectory import Trajectory

    scenario = Scenario(0.1, ScenarioID(country_id="DEU", map_name="Test", map_id=1))
    x = np.linspace(0.0, 100.0, 5)
    scenario.add_objects([Lanelet(np.stack([x, np.full(5, 3.5)], 1),
                                  np.stack([x, np.full(5, 1.75)], 1),
                                  np.stack([x, np.zeros(5)], 1), 100,
                                  lanelet_type={LaneletType.INTERSECTION})])
    shape = RectObstacleShape(width=1.8, length=4.5)
    for oid, kind in ((7, ObstacleType.BUS), (8, ObstacleType.BICYCLE)):
        init = InitialState(time_step=0, position=np.array([1.0, 1.75]), orientation=0.5,
                            velocity=4.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
        states = [KSState(time_step=t, position=np.array([1.0 + 0.4 * t, 1.75]),
                          orientation=0.5, velocity=4.0, steering_angle=0.0)
                  for t in range(1, 60)]
        scenario.add_objects(DynamicObstacle(oid, kind, shape, init, TrajectoryPrediction(
            Trajectory(1, states), shape)))
    path = tmp_path / "DEU_Test-1_1_T-1.xml"
    XMLFileWriter(scenario, PlanningProblemSet(), "t", "t", "t", tags=set()).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS)
    assert 'commonRoadVersion="2020a"' in path.read_text()
    record = read_commonroad_file(path)
    assert record.object_types == ["bus", "cyclist"]
    scenarios = file_windows(record, CommonRoadConfig())
    assert [sc.scenario_id for sc in scenarios] == ["DEU_Test-1_1_T-1/7/0"]  # cyclists not focal
    sc = scenarios[0]
    assert sc.track_ids == ["7", "8"] and sc.lanes.is_intersection.tolist() == [True]
    np.testing.assert_allclose(sc.velocity_mps[0, 0], [4 * np.cos(0.5), 4 * np.sin(0.5)],
                               rtol=1e-6)


# ----------------------------------------------------------------------------- bad input


def _edit(pattern: str, repl: str, count: int = 1) -> Callable[[str], str]:
    def apply(text: str) -> str:
        new, n = re.subn(pattern, repl, text, count=count)
        assert n, f"pattern {pattern!r} not found"
        return new
    return apply


def _only(*obstacles: str) -> Callable[[str], str]:
    def apply(text: str) -> str:
        lanes = "".join(re.findall(r"<lanelet id=.*?</lanelet>", text))
        return _document(lanes + "".join(obstacles))
    return apply


BAD_FILES = [
    ("valid", lambda t: t, None, ()),
    ("truncated", lambda t: t[: len(t) // 2], InputFormatError, ("malformed or truncated",)),
    ("not-xml", lambda t: "lanelet 1 2 3", InputFormatError, ("malformed",)),
    ("wrong-root", lambda t: "<scenario/>", InputFormatError, ("<scenario>", "<commonRoad>")),
    ("unknown-version", _edit('commonRoadVersion="2018b"', 'commonRoadVersion="2017a"'),
     UnsupportedVersionError, ("2017a", "2018b", "2020a")),
    ("no-version", _edit('commonRoadVersion="2018b"', ""), UnsupportedVersionError, ("None",)),
    ("bad-time-step-size", _edit('timeStepSize="0.1"', 'timeStepSize="fast"'),
     InvalidValueError, ("timeStepSize",)),
    ("missing-left-bound", _edit(r"<leftBound>.*?</leftBound>", ""), MissingElementError,
     ("lanelet 1", "<leftBound>")),
    ("bound-one-point", _edit(r"<rightBound><point>.*?</point><point>.*?</point>",
                              "<rightBound>"), MissingElementError, ("lanelet 1", "at least 2")),
    ("nan-lanelet", _edit(r"<x>100\.0</x>", "<x>nan</x>"), InvalidValueError,
     ("lanelet 1", "<leftBound> point 1", "NaN")),
    ("inf-lanelet", _edit(r"<y>7\.0</y>", "<y>-inf</y>"), InvalidValueError,
     ("lanelet 2", "<leftBound> point 0", "-inf")),
    ("huge-lanelet", _edit(r"<x>100\.0</x>", "<x>1e308</x>"), InvalidValueError,
     ("lanelet 1", "5e+307 m", "at most 1e+07 m")),
    ("absurd-speed", _edit(r"<velocity><exact>10\.0</exact>", "<velocity><exact>3000</exact>",
                           count=0), InvalidValueError, ("timeStepSize", "implies 0.000333 s")),
    ("heading-in-degrees", _edit(r"<orientation><exact>0\.0</exact>",
                                 "<orientation><exact>90.0</exact>", count=0),
     InvalidValueError, ("obstacle 10", "orientation 90 rad", "degrees given?")),
    ("nan-position", _edit(r"<x>3\.0</x>", "<x>nan</x>"), InvalidValueError,
     ("obstacle 10", "time step 3", "position")),
    ("inf-velocity", _edit(r"<velocity><exact>10\.0</exact>", "<velocity><exact>inf</exact>"),
     InvalidValueError, ("obstacle 10", "velocity")),
    ("non-numeric-x", _edit(r"<x>3\.0</x>", "<x>three</x>"), InputFormatError,
     ("obstacle 10", "state 2", "'three'")),
    ("missing-initial-velocity", _edit(r"(<initialState>.*?)<velocity>.*?</velocity>", r"\1"),
     MissingElementError, ("obstacle 10", "<initialState>", "<velocity>")),
    ("time-far-future", _edit(r"<time><exact>74</exact></time>",
                              "<time><exact>999999999999</exact></time>"),
     InvalidValueError, ("obstacle 10", "999999999999", "cells")),
    ("missing-state-time", _edit(r"(<state>.*?)<time><exact>5</exact></time>", r"\1"),
     InputFormatError, ("obstacle 10", "<time>")),
    ("empty-trajectory", _only("<obstacle id=\"10\"><role>dynamic</role><type>car</type>"
                               "<shape><rectangle><length>4</length><width>2</width></rectangle>"
                               "</shape>" + _state(0, 0, 1, 0, 1, "initialState") +
                               "<trajectory/></obstacle>"),
     MissingElementError, ("obstacle 10", "empty <trajectory>")),
    ("unknown-type", _edit("<type>car</type>", "<type>spaceship</type>"), InputFormatError,
     ("obstacle 10", "'spaceship'")),
    ("unknown-role", _edit("<role>dynamic</role>", "<role>parked</role>"), InputFormatError,
     ("obstacle 10", "'parked'")),
    ("duplicate-obstacle", _edit('<obstacle id="11">', '<obstacle id="10">'), DuplicateIdError,
     ("id 10", "obstacle")),
    ("duplicate-lanelet", _edit('<lanelet id="2">', '<lanelet id="1">'), DuplicateIdError,
     ("id 1", "lanelet")),
    ("obstacle-lanelet-clash", _edit('<obstacle id="13">', '<obstacle id="3">'),
     DuplicateIdError, ("id 3", "lanelet", "obstacle")),
    ("dangling-successor", _edit('<successor ref="3"/>', '<successor ref="999"/>'),
     DanglingReferenceError, ("lanelet 1", "999")),
    ("dangling-neighbour", _edit('<adjacentLeft ref="2"', '<adjacentLeft ref="77"'),
     DanglingReferenceError, ("lanelet 1", "77")),
    ("no-dynamic-obstacles", _only(), EmptyInputError, ("no dynamic obstacles",)),
    ("no-usable-vehicles", _only(_obstacle(12, list(range(80)), "2018b", kind="pedestrian")),
     EmptyInputError, ("no usable vehicles", "pedestrian")),
]


@pytest.mark.parametrize(("case", "mutate", "error", "fragments"), BAD_FILES,
                         ids=[c[0] for c in BAD_FILES])
def test_bad_files(tmp_path: Path, case: str, mutate: Callable[[str], str],
                   error: type[Exception] | None, fragments: tuple[str, ...]) -> None:
    path = tmp_path / "ZAM_Test-1_1_T-1.xml"
    path.write_text(mutate(tiny_scenario_xml("2018b")))
    if error is None:
        assert len(file_windows(read_commonroad_file(path), CommonRoadConfig())) == 5
        return
    with pytest.raises(error) as info:
        file_windows(read_commonroad_file(path), CommonRoadConfig())
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, f"{case}: {fragment!r} not in {message!r}"


def _setup_empty_dir(tmp: Path) -> list[Path]:
    (tmp / "empty").mkdir()
    (tmp / "empty" / "notes.txt").write_text("no xml here")
    return [tmp / "empty"]


def _setup_short_tracks(tmp: Path) -> list[Path]:
    path = tmp / "ZAM_Short-1_1_T-1.xml"
    path.write_text(_document(_lanelet(1, 0.0) + _obstacle(10, list(range(54)), "2018b")))
    return [path]


def _setup_same_stem(tmp: Path) -> list[Path]:
    for sub in ("a", "b"):
        (tmp / sub).mkdir()
        (tmp / sub / "ZAM_Test-1_1_T-1.xml").write_text(tiny_scenario_xml())
    return [tmp / "a", tmp / "b"]


def _setup_missing(tmp: Path) -> list[Path]:
    return [tmp / "nowhere"]


BAD_RUNS = [
    ("empty-directory", _setup_empty_dir, {}, EmptyInputError, ("no .xml files",)),
    ("no-window-at-all", _setup_short_tracks, {}, TrackTooShortError, ("54", "55")),
    ("duplicate-stems", _setup_same_stem, {}, DuplicateIdError, ("ZAM_Test-1_1_T-1",)),
    ("missing-path", _setup_missing, {}, InputFormatError, ("nowhere",)),
    ("empty-split", _setup_short_tracks, {"split": Split.VAL}, EmptyInputError,
     ("split val",)),
]


@pytest.mark.parametrize(("case", "setup", "overrides", "error", "fragments"), BAD_RUNS,
                         ids=[c[0] for c in BAD_RUNS])
def test_bad_runs(tmp_path: Path, case: str, setup: Callable[[Path], list[Path]],
                  overrides: dict, error: type[Exception], fragments: tuple[str, ...]) -> None:
    inputs = setup(tmp_path)
    with pytest.raises(error) as info:
        adapter = CommonRoadAdapter(inputs, CommonRoadConfig(**overrides))
        convert(adapter, tmp_path / "out")
    for fragment in fragments:
        assert fragment in str(info.value), f"{case}: {fragment!r} not in {info.value}"
    assert not list((tmp_path / "out").glob("shard-*.parquet"))


@pytest.mark.parametrize(
    "overrides",
    [{"history_steps": 0}, {"history_steps": 1}, {"extra_steps": -1}, {"stride_steps": 1.5},
     {"lane_radius_m": 0.0}, {"lane_radius_m": float("nan")}, {"lane_radius_m": 2e7},
     {"val_fraction": 1.5}, {"split": "val"}, {"focal_types": ("car",)}],
    ids=["history-0", "history-1", "extra-negative", "stride-float", "radius-0", "radius-nan",
         "radius-above-coordinates", "fraction-above-1", "split-string", "focal-type-unknown"],
)
def test_config_rejects(overrides: dict) -> None:
    with pytest.raises(ConfigError):
        CommonRoadConfig(**overrides)


# ----------------------------------------------------------------------------- real files


@pytest.fixture(scope="module")
def real_small(ngsim_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cr_real")
    adapter = CommonRoadAdapter([ngsim_dir / n for n in (*REAL_SMALL, REAL_SET_BASED)])
    manifest = convert(adapter, out, shard_size=3)
    return out, {"manifest": manifest, "stats": adapter.stats}


def test_real_files_round_trip(ngsim_dir: Path, real_small: tuple[Path, dict]) -> None:
    out, info = real_small
    stats = info["stats"]
    assert stats.files == 3 and stats.windows == 8
    assert stats.files_without_windows == [REAL_SET_BASED]
    assert info["manifest"]["num_rows"] == 8 and len(info["manifest"]["shards"]) == 3
    loaded = load_scenarios(out)
    direct = [sc for name in REAL_SMALL
              for sc in file_windows(read_commonroad_file(ngsim_dir / name), CommonRoadConfig())]
    # Files are read in name order: Peach before US101.
    direct.sort(key=lambda sc: sc.source_file.rsplit("/", 1)[-1])
    assert [sc.scenario_id for sc in loaded] == [sc.scenario_id for sc in direct]
    for got, want in zip(loaded, direct, strict=True):
        np.testing.assert_array_equal(got.xy_m, want.xy_m)
        np.testing.assert_array_equal(got.valid, want.valid)
        np.testing.assert_array_equal(got.heading_rad, want.heading_rad)
        np.testing.assert_array_equal(got.lanes.lane_ids, want.lanes.lane_ids)
        assert got.source_ids == want.source_ids
        assert got.dataset == "commonroad" and got.sample_rate_hz == 10.0
        assert got.valid[got.focal_index].all()
        assert got.lanes.num_lanes > 0
        assert set(got.object_types) <= {"vehicle"}


def test_real_file_tracks_match_the_xml(ngsim_dir: Path) -> None:
    path = ngsim_dir / REAL_SMALL[0]
    record = read_commonroad_file(path)
    text = path.read_text()
    first_id = int(re.search(r'<obstacle id="(\d+)"', text).group(1))
    init = re.search(rf'<obstacle id="{first_id}">.*?<initialState>(.*?)</initialState>', text,
                     re.S).group(1)
    x, y = (float(v) for v in re.findall(r"<[xy]>([^<]+)</[xy]>", init)[:2])
    row = record.obstacle_ids.tolist().index(first_id)
    step = int(re.search(r"<time>\s*<exact>(\d+)", init).group(1)) - record.first_step
    np.testing.assert_allclose(record.xy_m[row, step], [x, y])
    assert record.valid[row, step]
    speed = np.hypot(*record.velocity_mps[record.valid].T)
    assert np.all(np.isfinite(speed)) and speed.max() < 40.0


def test_parallel_equals_serial(ngsim_dir: Path, tmp_path: Path) -> None:
    files = [ngsim_dir / n for n in REAL_SMALL]
    serial = convert(CommonRoadAdapter(files), tmp_path / "serial")
    parallel = convert(CommonRoadAdapter(files, workers=2), tmp_path / "parallel")
    assert [s["sha256"] for s in serial["shards"]] == [s["sha256"] for s in parallel["shards"]]
    assert serial["config_hash"] == parallel["config_hash"]


def test_parallel_error_keeps_its_type(tmp_path: Path) -> None:
    inputs = tmp_path / "in"  # beside the output: one inside its input is refused first
    inputs.mkdir()
    good = inputs / "ZAM_Test-1_1_T-1.xml"
    good.write_text(tiny_scenario_xml())
    bad = inputs / "ZAM_Test-2_1_T-1.xml"
    bad.write_text(tiny_scenario_xml().replace('<successor ref="3"/>', '<successor ref="9"/>'))
    adapter = CommonRoadAdapter([inputs], workers=2)
    with pytest.raises(DanglingReferenceError, match="ZAM_Test-2_1_T-1.xml: lanelet 1"):
        convert(adapter, tmp_path / "out")
    assert not list((tmp_path / "out").glob("shard-*.parquet"))


def test_cli_import(ngsim_dir: Path, tmp_path: Path) -> None:
    from teachers.cli.main import cli

    out = tmp_path / "cli_out"
    args = ["data", "import", "commonroad", *(str(ngsim_dir / n) for n in REAL_SMALL),
            "--out", str(out), "--split", "all", "--history-steps", "20", "--future-steps",
            "30", "--extra-steps", "5", "--stride", "10", "--lane-radius-m", "60",
            "--shard-size", "4"]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "wrote 8 scenarios in 2 shard(s)" in result.output
    scenarios = load_scenarios(out)
    assert len(scenarios) == 8
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["source"] == "commonroad"
    assert manifest["config"]["lane_radius_m"] == 60.0
    assert sorted(manifest["inputs"]) == sorted(REAL_SMALL)
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert again.exit_code == 0 and "up to date" in again.output
    bad = CliRunner().invoke(cli, [*args[:4], "--out", str(out), "--stride", "0"])
    assert bad.exit_code == 2 and "--stride" in bad.output


def test_library_warnings_are_counted_not_printed(ngsim_dir: Path, tmp_path: Path,
                                                  capfd: pytest.CaptureFixture[str]) -> None:
    # USA_Peach-1_1 carries the scenario tag 'illegal_cut_in', which commonroad-io's reader
    # reports through its logger; the import prints one summary line instead.
    from teachers.cli.main import cli

    record = read_commonroad_file(ngsim_dir / "USA_Peach-1_1_T-1.xml")
    assert any("illegal_cut_in" in m for m in record.library_messages)
    result = CliRunner().invoke(cli, ["data", "import", "commonroad",
                                      str(ngsim_dir / "USA_Peach-1_1_T-1.xml"),
                                      str(ngsim_dir / "USA_US101-22_1_T-1.xml"),
                                      "--out", str(tmp_path / "out")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if "commonroad-io warned" in line]
    assert len(notes) == 1 and "1 file(s)" in notes[0] and "illegal_cut_in" in notes[0]
    captured = capfd.readouterr()
    assert "Scenario tag" not in captured.err and "Scenario tag" not in captured.out


def _bent_obstacle(oid: int, steps: int, dt_s: float, bend_after_s: float | None) -> str:
    """A car east at 10 m/s whose path bends north after ``bend_after_s`` (None: never)."""
    states = []
    x = y = heading = 0.0
    for k in range(steps):
        if bend_after_s is not None and k * dt_s > bend_after_s + 1e-9:
            heading += 0.3 * dt_s
        if k:
            x += 10.0 * dt_s * np.cos(heading)
            y += 10.0 * dt_s * np.sin(heading)
        states.append(_state(k, round(x, 5), round(1.75 + y, 5), round(heading, 6), 10.0,
                             "initialState" if k == 0 else "state"))
    shape = "<shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>"
    return (f'<obstacle id="{oid}"><role>dynamic</role><type>car</type>{shape}{states[0]}'
            f"<trajectory>{''.join(states[1:])}</trajectory></obstacle>")


@pytest.mark.parametrize("dt_s", [0.1, 0.04], ids=["10-hz", "25-hz-resampled"])
def test_what_a_window_observes_does_not_depend_on_its_future(tmp_path: Path,
                                                              dt_s: float) -> None:
    # window 0 of the car observes 0 .. 1.9 s; bending its path only after 1.9 s must leave
    # every observed array and model input of that window byte-identical
    steps = int(round(7.5 / dt_s))
    files = []
    for name, bend in (("a", None), ("b", 1.9)):
        body = _lanelet(1, 0.0, x1=400.0) + _bent_obstacle(10, steps, dt_s, bend)
        text = _document(body).replace('timeStepSize="0.1"', f'timeStepSize="{dt_s}"')
        (tmp_path / name).mkdir()
        path = tmp_path / name / "ZAM_Test-1_1_T-1.xml"
        path.write_text(text)
        files.append(path)
    first = [next(s for s in CommonRoadAdapter([p], CommonRoadConfig()).scenarios()
                  if s.source_ids["start_step"] == 0) for p in files]
    assert_future_does_not_leak(*first)
