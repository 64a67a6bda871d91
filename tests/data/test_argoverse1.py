"""Argoverse 1 adapter: kinematics, synthetic CSVs and vector maps, bad inputs, the CLI."""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cli.main import cli
from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.argoverse1 import (
    Argoverse1Adapter,
    Argoverse1Config,
    kinematics_from_positions,
    read_av1_vector_map,
)
from teachers.data.sources.base import convert
from teachers.errors import (
    ColumnTypeError,
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    TrackTooShortError,
)

T0 = 315969629.0195
AGENT = "00000000-0000-0000-0000-0000000a6e47"
AV = "00000000-0000-0000-0000-000000000000"
PARKED = "00000000-0000-0000-0000-00000000b0b0"
GAPPY = "00000000-0000-0000-0000-00000000cafe"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


# ----------------------------------------------------------------------------- synthetic data


def track_rows(steps: int = 50, city: str = "PIT") -> list[list[Any]]:
    """Rows of a small scene: AGENT east at 10 m/s, AV north at 5 m/s, a parked car, and a
    car seen at steps 10..39 with a gap at 20..24; timestamps jitter by a few ms."""
    rng = np.random.default_rng(3)
    rows: list[list[Any]] = []
    for k in range(steps):
        t = T0 + 0.1 * k + rng.uniform(-0.004, 0.004)
        rows.append([t, AGENT, "AGENT", 100.0 + 1.0 * k, 200.0, city])
        rows.append([t, AV, "AV", 120.0, 180.0 + 0.5 * k, city])
        rows.append([t, PARKED, "OTHERS", 90.0, 210.0, city])
        if 10 <= k < 40 and not 20 <= k < 25:
            rows.append([t, GAPPY, "OTHERS", 80.0 + 0.3 * k, 190.0 + 0.4 * k, city])
    return rows


def csv_text(rows: list[list[Any]], header: str = HEADER) -> str:
    return "\n".join([header, *(",".join(f"{v:.6f}" if isinstance(v, float) else str(v)
                                         for v in row) for row in rows)]) + "\n"


def write_csv(root: Path, rows: list[list[Any]], name: str = "1234", header: str = HEADER
              ) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{name}.csv"
    path.write_text(csv_text(rows, header))
    return path


LANES = [
    # lane_id, points, successors, predecessors, left, right, is_intersection
    (1001, [(50, 200), (100, 200), (150, 200)], [1002], [9999], 1003, None, False),
    (1002, [(150, 200), (200, 201), (250, 202)], [1004], [1001], None, None, True),
    (1003, [(50, 203.5), (150, 203.5)], [], [], None, 1001, False),
    (1004, [(1000, 200), (1100, 200)], [], [1002], None, None, False),
]


def vector_map_xml(lanes: list[tuple[Any, ...]] = LANES, extra_way: str = "",
                   node_offset: int = 0) -> str:
    nodes, ways, next_node = [], [], node_offset
    for lane_id, points, succ, pred, left, right, inter in lanes:
        refs = []
        for x, y in points:
            nodes.append(f'  <node id="{next_node}" x="{x}" y="{y}" />')
            refs.append(f'    <nd ref="{next_node}" />')
            next_node += 1
        tags = [
            '    <tag k="has_traffic_control" v="False" />',
            '    <tag k="turn_direction" v="NONE" />',
            f'    <tag k="is_intersection" v="{inter}" />',
            f'    <tag k="l_neighbor_id" v="{left}" />',
            f'    <tag k="r_neighbor_id" v="{right}" />',
        ]
        links = [f'    <tag k="predecessor" v="{p}" />' for p in pred]
        links += [f'    <tag k="successor" v="{s}" />' for s in succ]
        ways.append("\n".join([f'  <way lane_id="{lane_id}">', *tags, *refs, *links,
                               "  </way>"]))
    return "\n".join(['<?xml version="1.0" encoding="utf-8"?>', "<ArgoverseVectorMap>", *nodes,
                      *ways, extra_way, "</ArgoverseVectorMap>"]) + "\n"


def write_maps(map_dir: Path, pit: str | None = None) -> Path:
    map_dir.mkdir(parents=True, exist_ok=True)
    (map_dir / "pruned_argoverse_PIT_10314_vector_map.xml").write_text(pit or vector_map_xml())
    mia = [(7, [(0, 0), (10, 0)], [], [], None, None, False)]
    (map_dir / "pruned_argoverse_MIA_10316_vector_map.xml").write_text(vector_map_xml(mia))
    return map_dir


# ----------------------------------------------------------------------------- kinematics


def _line(steps: int, start: tuple[float, float], v: tuple[float, float]) -> np.ndarray:
    k = np.arange(steps)[:, None] * 0.1
    return np.asarray(start) + k * np.asarray(v)


def _stop_after(steps: int, stop: int) -> np.ndarray:
    xy = _line(steps, (0, 0), (0, 5))
    xy[stop:] = xy[stop]
    return xy


def _first_zero(values: np.ndarray) -> np.ndarray:
    """``values`` with step 0 zeroed: a track's first step has no earlier one."""
    out = np.array(values, np.float64)
    out[0] = 0.0
    return out


@pytest.mark.parametrize(
    ("xy", "valid", "velocity", "heading"),
    [
        (np.zeros((20, 2)), np.ones(20, bool), np.zeros((20, 2)), np.zeros(20)),
        (_line(20, (3, 4), (10, 0)), np.ones(20, bool),
         _first_zero(np.tile([10.0, 0.0], (20, 1))), np.zeros(20)),
        (_line(20, (0, 0), (3, 4)), np.ones(20, bool), _first_zero(np.tile([3.0, 4.0], (20, 1))),
         _first_zero(np.full(20, math.atan2(4, 3)))),
        # steps 3, 10, 17 missing: 4, 11, 18 have no backward difference and hold pi
        (_line(20, (0, 0), (-2, 0)), np.arange(20) % 7 != 3, None,
         _first_zero(np.where(np.arange(20) % 7 != 3, math.pi, 0.0))),
        (_stop_after(30, 10), np.ones(30, bool), None, _first_zero(np.full(30, math.pi / 2))),
        # at rest for 10 steps, then south at 4 m/s: the trailing mean reaches 0.8 m/s at step
        # 11; before it the heading is 0 (nothing earlier says where it points)
        (np.concatenate([np.zeros((10, 2)), _line(10, (0, 0), (0, -4))]), np.ones(20, bool),
         None, np.where(np.arange(20) >= 11, -math.pi / 2, 0.0)),
        (_line(5, (0, 0), (10, 0)), np.array([False, False, True, False, False]),
         np.zeros((5, 2)), np.zeros(5)),
    ],
    ids=["stationary", "straight-east", "diagonal", "gaps-west", "stop-holds-heading",
         "start-from-rest-causal", "isolated-step"],
)
def test_kinematics_table(xy: np.ndarray, valid: np.ndarray, velocity: np.ndarray | None,
                          heading: np.ndarray) -> None:
    vel, head = kinematics_from_positions(xy[None], valid[None], 0.1)
    if velocity is not None:
        np.testing.assert_allclose(vel[0], velocity, atol=1e-9)
    np.testing.assert_allclose(head[0], heading, atol=1e-9)
    assert np.all(vel[0][~valid] == 0) and np.all(head[0][~valid] == 0)


def test_kinematics_constant_velocity_exact_across_gaps() -> None:
    xy = _line(30, (5, 5), (6, -2))
    valid = np.ones(30, bool)
    valid[[4, 12, 13, 14]] = False
    vel, _ = kinematics_from_positions(xy[None], valid[None], 0.1)
    has = valid & np.roll(valid, 1)  # a backward difference: not step 0, not after a gap
    has[0] = False
    np.testing.assert_allclose(vel[0][has], np.tile([6.0, -2.0], (has.sum(), 1)), atol=1e-9)
    assert np.all(vel[0][~has] == 0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), cut=st.integers(1, 24), smooth=st.integers(1, 7))
def test_kinematics_never_read_a_later_step(seed: int, cut: int, smooth: int) -> None:
    rng = np.random.default_rng(seed)
    xy = np.cumsum(rng.normal(0, 1.0, (3, 25, 2)), axis=1)
    valid = rng.random((3, 25)) > 0.2
    other = xy.copy()
    other[:, cut:] += rng.normal(0, 5.0, (3, 25 - cut, 2))  # only steps >= cut change
    vel, head = kinematics_from_positions(xy, valid, 0.1, smooth)
    vel2, head2 = kinematics_from_positions(other, valid, 0.1, smooth)
    assert vel[:, :cut].tobytes() == vel2[:, :cut].tobytes()
    assert head[:, :cut].tobytes() == head2[:, :cut].tobytes()


def test_kinematics_smoothing_reduces_noise() -> None:
    rng = np.random.default_rng(0)
    xy = _line(50, (0, 0), (10, 0)) + rng.normal(0, 0.05, (50, 2))
    raw, _ = kinematics_from_positions(xy[None], np.ones((1, 50), bool), 0.1, smooth_steps=1)
    smooth, _ = kinematics_from_positions(xy[None], np.ones((1, 50), bool), 0.1, smooth_steps=5)
    assert np.std(smooth[0, :, 1]) < 0.6 * np.std(raw[0, :, 1])


@settings(max_examples=40, deadline=None)
@given(angle=st.floats(-math.pi, math.pi), shift=st.tuples(st.floats(-1e4, 1e4),
                                                             st.floats(-1e4, 1e4)),
       seed=st.integers(0, 2**16))
def test_kinematics_translation_invariant_rotation_equivariant(
        angle: float, shift: tuple[float, float], seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = np.cumsum(rng.normal(0, 1.0, (3, 25, 2)), axis=1)
    valid = rng.random((3, 25)) > 0.2
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    vel, head = kinematics_from_positions(xy, valid, 0.1)
    vel2, head2 = kinematics_from_positions(xy @ rot.T + np.asarray(shift), valid, 0.1)
    np.testing.assert_allclose(vel2, vel @ rot.T, atol=1e-6)
    moving = np.hypot(vel[..., 0], vel[..., 1]) > 0.6  # clear of the hold threshold
    turned = np.angle(np.exp(1j * (head2 - head - angle)))
    np.testing.assert_allclose(turned[moving & valid], 0.0, atol=1e-6)


# ----------------------------------------------------------------------------- scenarios


def test_csv_with_map_round_trip(tmp_path: Path) -> None:
    write_csv(tmp_path / "csv", track_rows())
    write_csv(tmp_path / "csv", track_rows(city="MIA"), name="77")
    adapter = Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv",
                                                 map_dir=write_maps(tmp_path / "maps")))
    manifest = convert(adapter, tmp_path / "out")
    assert manifest["num_rows"] == 2 and manifest["config"]["with_map"] is True
    assert set(manifest["inputs"]) == {"1234.csv", "77.csv",
                                       "map/pruned_argoverse_PIT_10314_vector_map.xml",
                                       "map/pruned_argoverse_MIA_10316_vector_map.xml"}
    sc, mia = load_scenarios(tmp_path / "out")
    assert (sc.scenario_id, mia.scenario_id) == ("1234", "77")
    assert sc.dataset == "av1" and sc.source_ids == {"scenario_id": "1234", "city": "PIT"}
    assert (sc.history_steps, sc.future_steps, sc.num_steps) == (20, 30, 50)
    assert sc.track_ids == [AGENT, AV, PARKED, GAPPY] and sc.focal_track_id == AGENT
    assert sc.object_types == ["vehicle"] * 4
    np.testing.assert_array_equal(sc.xy_m[0, :, 0], 100.0 + np.arange(50))
    np.testing.assert_allclose(sc.velocity_mps[0, 1:], np.tile([10.0, 0.0], (49, 1)), atol=1e-4)
    np.testing.assert_allclose(sc.heading_rad[1, 1:], math.pi / 2, atol=1e-6)
    assert sc.heading_rad[1, 0] == 0.0  # nothing before a track's first step says where it points
    assert sc.valid[:3].all()
    expected_gappy = (np.arange(50) >= 10) & (np.arange(50) < 40)
    expected_gappy[20:25] = False
    np.testing.assert_array_equal(sc.valid[3], expected_gappy)
    assert np.all(sc.xy_m[3][~expected_gappy] == 0)

    # Focal at step 19 is (119, 200): lane 1004 is ~880 m away and dropped with its reference.
    lanes = sc.lanes
    assert lanes.lane_ids.tolist() == [1001, 1002, 1003]
    assert [s.tolist() for s in lanes.successors] == [[1002], [], []]
    assert [p.tolist() for p in lanes.predecessors] == [[], [1001], []]  # 9999: outside the file
    assert lanes.left_neighbor.tolist() == [1003, -1, -1]
    assert lanes.right_neighbor.tolist() == [-1, -1, 1001]
    assert lanes.is_intersection.tolist() == [False, True, False]
    np.testing.assert_array_equal(lanes.centerlines_m[1], [[150, 200], [200, 201], [250, 202]])
    assert adapter.external_refs_pruned == 1
    assert mia.lanes.lane_ids.tolist() == []  # the MIA lane is ~230 m from the agent

    shards = str(tmp_path / "out" / "shard-*.parquet")
    frame = pl.read_parquet(shards).select("scenario_id", pl.col("lanes").list.len().alias("n"))
    assert frame.rows() == [("1234", 3), ("77", 0)]
    assert duckdb.sql(f"SELECT sum(len(tracks)) FROM read_parquet('{shards}')").fetchall() == [(8,)]


def test_vector_map_reader_keeps_every_lane(tmp_path: Path) -> None:
    graph = read_av1_vector_map(write_maps(tmp_path) / "pruned_argoverse_PIT_10314_vector_map"
                                  ".xml")
    assert graph.lane_ids.tolist() == [1001, 1002, 1003, 1004]
    assert graph.external_refs_pruned == 1
    everything = graph.crop(np.array([500.0, 200.0]), 1e5)
    assert [s.tolist() for s in everything.successors] == [[1002], [1004], [], []]


def test_without_map_warns_and_has_no_lanes(tmp_path: Path,
                                            caplog: pytest.LogCaptureFixture) -> None:
    write_csv(tmp_path / "csv", track_rows())
    with caplog.at_level(logging.WARNING, logger="teachers.data.sources.argoverse1"):
        convert(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv")), tmp_path / "out")
    assert "no map directory" in caplog.text
    (sc,) = load_scenarios(tmp_path / "out")
    assert sc.lanes.num_lanes == 0


def test_longer_csv_keeps_extra_steps(tmp_path: Path) -> None:
    write_csv(tmp_path / "csv", track_rows(steps=60))
    (sc,) = list(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv")).scenarios())
    assert sc.num_steps == 60


# ----------------------------------------------------------------------------- bad inputs

Writer = Callable[[Path], None]


def rows_changed(change: Callable[[list[list[Any]]], list[list[Any]]]) -> Writer:
    def write(root: Path) -> None:
        write_csv(root / "csv", change(track_rows()))
    return write


def retype(track: str, object_type: str) -> Writer:
    return rows_changed(lambda rows: [[*r[:2], object_type if r[1] == track else r[2], *r[3:]]
                                      for r in rows])


def city_without_map(root: Path) -> None:
    write_csv(root / "csv", track_rows(city="WAS"))
    write_maps(root / "maps")


def raw_csv(text: str) -> Writer:
    def write(root: Path) -> None:
        (root / "csv").mkdir(parents=True)
        (root / "csv" / "1234.csv").write_text(text)
    return write


def set_cell(track: str, step: int, column: int, value: Any) -> Writer:
    def change(rows: list[list[Any]]) -> list[list[Any]]:
        hits = [r for r in rows if r[1] == track]
        hits[step][column] = value
        return rows
    return rows_changed(change)


def drop_steps(track: str, steps: set[int]) -> Writer:
    def change(rows: list[list[Any]]) -> list[list[Any]]:
        mine = [i for i, r in enumerate(rows) if r[1] == track]
        gone = {mine[s] for s in steps}
        return [r for i, r in enumerate(rows) if i not in gone]
    return rows_changed(change)


def truncated_csv(root: Path) -> None:
    text = csv_text(track_rows())
    raw_csv(text[: len(text) // 2].rsplit(",", 2)[0] + "\n")(root)


def bad_map(pit: str) -> Writer:
    def write(root: Path) -> None:
        write_csv(root / "csv", track_rows())
        write_maps(root / "maps", pit)
    return write


def map_with(index: int, **changes: Any) -> str:
    lanes = [list(lane) for lane in LANES]
    fields = ["lane_id", "points", "succ", "pred", "left", "right", "inter"]
    for key, value in changes.items():
        lanes[index][fields.index(key)] = value
    return vector_map_xml([tuple(lane) for lane in lanes])


SCENE = "1234.csv: scenario 1234"
MAP = "pruned_argoverse_PIT_10314_vector_map.xml"

BAD_INPUTS: list[tuple[str, Writer, type[Exception], list[str]]] = [
    ("empty-directory", lambda root: (root / "csv").mkdir(parents=True), EmptyInputError,
     ["no *.csv"]),
    ("zero-bytes", raw_csv(""), EmptyInputError, [SCENE, "empty file"]),
    ("header-only", raw_csv(HEADER + "\n"), EmptyInputError, [SCENE, "header only"]),
    ("truncated", truncated_csv, InputFormatError, [SCENE, "malformed or truncated"]),
    ("missing-column", raw_csv(csv_text([r[:4] + r[5:] for r in track_rows()],
                                        "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,CITY_NAME")),
     MissingColumnError, [SCENE, "'Y'"]),
    ("wrong-dtype", set_cell(AGENT, 3, 3, "east"), ColumnTypeError,
     [SCENE, "column 'X'", "'east'"]),
    ("nan-x", set_cell(AV, 5, 3, "nan"), InvalidValueError, [SCENE, f"track {AV}", "'X'", "NaN"]),
    ("inf-y", set_cell(AV, 5, 4, "inf"), InvalidValueError, [SCENE, f"track {AV}", "Y=inf"]),
    ("duplicate-step", rows_changed(lambda rows: rows + [rows[8]]), DuplicateIdError,
     [SCENE, f"track {PARKED}", "step 2"]),
    ("no-agent", rows_changed(lambda rows: [r for r in rows if r[2] != "AGENT"]),
     DanglingReferenceError, [SCENE, "AGENT"]),
    ("two-agents", retype(AV, "AGENT"), DuplicateIdError, [SCENE, AGENT, AV, "exactly one"]),
    ("mixed-type", set_cell(AV, 7, 2, "OTHERS"), InvalidValueError,
     [SCENE, f"track {AV}", "'AV'", "'OTHERS'"]),
    ("agent-missing-step-19", drop_steps(AGENT, {19}), TrackTooShortError,
     [SCENE, f"track {AGENT}", "step 19"]),
    ("agent-missing-future", drop_steps(AGENT, {33, 34}), TrackTooShortError,
     [SCENE, f"track {AGENT}", "step 33"]),
    ("too-short", rows_changed(lambda rows: [r for r in rows if r[0] < T0 + 2.95]),
     TrackTooShortError, [SCENE, "30 distinct timestamps", "50"]),
    ("unknown-type", retype(PARKED, "ALIEN"), InvalidValueError,
     [SCENE, f"track {PARKED}", "'ALIEN'"]),
    ("mixed-city", set_cell(PARKED, 4, 5, "MIA"), InvalidValueError, [SCENE, "MIA", "PIT"]),
    ("map-malformed", bad_map("<ArgoverseVectorMap><node id='1'"), InputFormatError,
     [SCENE, MAP, "not a readable"]),
    ("map-unknown-node", bad_map(vector_map_xml().replace('<nd ref="4" />', '<nd ref="404" />')),
     DanglingReferenceError, [SCENE, MAP, "lane 1002", "node 404"]),
    ("map-dangling-neighbour", bad_map(map_with(2, right=5555)), DanglingReferenceError,
     [SCENE, MAP, "lane 1003", "5555"]),
    ("map-one-node-lane", bad_map(map_with(2, points=[(50, 203.5)])), InvalidValueError,
     [SCENE, MAP, "lane 1003", "at least 2"]),
    ("map-duplicate-lane", bad_map(map_with(3, lane_id=1001)), DuplicateIdError,
     [SCENE, MAP, "lane id 1001"]),
    ("map-bad-bool", bad_map(map_with(0, inter="maybe")), InvalidValueError,
     [SCENE, MAP, "lane 1001", "'maybe'"]),
    ("map-missing-tag", bad_map(vector_map_xml().replace(
        '<tag k="r_neighbor_id" v="None" />', "", 1)), InputFormatError,
     [SCENE, MAP, "lane 1001", "r_neighbor_id"]),
    ("map-bad-successor", bad_map(map_with(0, succ=["next"])), ColumnTypeError,
     [SCENE, MAP, "lane 1001", "next"]),
    ("city-without-map", city_without_map, InputFormatError, [SCENE, "WAS", "['MIA', 'PIT']"]),
]


@pytest.mark.parametrize(("write", "error", "needles"), [c[1:] for c in BAD_INPUTS],
                         ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_raises_named_error(write: Writer, error: type[Exception], needles: list[str],
                                      tmp_path: Path) -> None:
    write(tmp_path)
    map_dir = tmp_path / "maps" if (tmp_path / "maps").exists() else None
    adapter = Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv", map_dir=map_dir))
    with pytest.raises(error) as info:
        convert(adapter, tmp_path / "out")
    assert type(info.value) is error, repr(info.value)
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def app() -> Any:
    return cli


def test_cli_import_with_map(app: Any, tmp_path: Path) -> None:
    write_csv(tmp_path / "csv", track_rows())
    write_maps(tmp_path / "maps")
    result = CliRunner().invoke(app, ["data", "import", "av1", str(tmp_path / "csv"), "--out",
                                      str(tmp_path / "out"), "--map-dir", str(tmp_path / "maps"),
                                      "--lane-radius-m", "10", "--shard-size", "3"])
    assert result.exit_code == 0, result.output
    assert "wrote 1 scenarios in 1 shard(s)" in result.output and "warning" not in result.output
    (sc,) = load_scenarios(tmp_path / "out")
    assert sc.lanes.lane_ids.tolist() == [1001, 1003]


def test_cli_without_map_warns(app: Any, tmp_path: Path) -> None:
    write_csv(tmp_path / "csv", track_rows())
    result = CliRunner().invoke(app, ["data", "import", "av1", str(tmp_path / "csv"), "--out",
                                      str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "warning: no --map-dir given" in result.stderr
    assert load_scenarios(tmp_path / "out")[0].lanes.num_lanes == 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--map-dir", "{empty}"], "no pruned_argoverse_"),
        (["--map-dir", "{missing}"], "does not exist"),
        (["--lane-radius-m", "0"], "--lane-radius-m"),
        (["--shard-size", "-3"], "--shard-size"),
    ],
    ids=["map-dir-without-maps", "map-dir-missing", "radius-zero", "shard-size-negative"],
)
def test_cli_rejects_bad_options_at_parse_time(app: Any, tmp_path: Path, args: list[str],
                                               needle: str) -> None:
    write_csv(tmp_path / "csv", track_rows())
    (tmp_path / "empty").mkdir()
    args = [a.format(empty=tmp_path / "empty", missing=tmp_path / "missing") for a in args]
    result = CliRunner().invoke(app, ["data", "import", "av1", str(tmp_path / "csv"), "--out",
                                      str(tmp_path / "out"), *args])
    assert result.exit_code == 2 and needle in result.output, result.output
    assert not (tmp_path / "out").exists()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), radius=st.floats(5.0, 400.0))
def test_city_map_crop_prefilter_is_exact(seed: int, radius: float) -> None:
    """City-wide maps (> 256 lanes) take the bounding-box prefilter; it must drop nothing."""
    from teachers.data.view.lanes import LaneGraph, polyline_distances_m

    rng = np.random.default_rng(seed)
    num = 600
    counts = rng.integers(2, 6, num)
    starts = np.repeat(rng.uniform(-2000, 2000, (num, 2)), counts, axis=0)
    points = starts + rng.normal(0, 40, (int(counts.sum()), 2))
    ids = np.arange(num, dtype=np.int64) * 7 + 1
    succ = ids[rng.integers(0, num, num)]
    graph = LaneGraph.build("city", ids, points, counts, succ, np.ones(num, np.int64),
                            np.zeros(0, np.int64), np.zeros(num, np.int64),
                            np.full(num, -1), np.full(num, -1), np.zeros(num, bool))
    center = rng.uniform(-1500, 1500, 2)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    expected = ids[polyline_distances_m(points, offsets, center) <= radius]
    lanes = graph.crop(center, radius)
    assert lanes.lane_ids.tolist() == expected.tolist()
    lanes.validate("city")



def test_steps_are_the_distinct_timestamps_as_recorded(tmp_path: Path) -> None:
    # real AV1 sweeps are 0.09 .. 0.135 s apart: round((t - t0) * 10) would put two sweeps on
    # one step or let 50 sweeps span 53 steps; the i-th distinct timestamp is step i
    gaps = np.tile([0.09, 0.135, 0.1, 0.105], 13)[:49]
    times = T0 + np.concatenate([[0.0], np.cumsum(gaps)])
    rows = track_rows()
    by_step = sorted({r[0] for r in rows})
    remap = dict(zip(by_step, times.tolist(), strict=True))
    write_csv(tmp_path / "csv", [[remap[r[0]], *r[1:]] for r in rows])
    # rounding would have shifted the sweeps: the last one lands on step 56, not 49
    assert round((times[49] - T0) * 10) != 49
    (sc,) = list(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv")).scenarios())
    assert sc.num_steps == 50
    np.testing.assert_array_equal(sc.xy_m[0, :, 0], 100.0 + np.arange(50))  # sweep i at step i
    assert sc.xy_m[0, sc.history_steps - 1, 0] == 119.0  # the 20th sweep ends the history


@pytest.mark.parametrize(("gap_s", "needle"), [(0.5, "0.5 s"), (100.0, "100 s"),
                                               (0.001, "0.001 s")],
                         ids=["2-hz", "milliseconds-as-seconds-x1000", "kHz"])
def test_a_file_not_at_10_hz_is_refused(tmp_path: Path, gap_s: float, needle: str) -> None:
    rows = track_rows()
    by_step = sorted({r[0] for r in rows})
    remap = {t: T0 + gap_s * i for i, t in enumerate(by_step)}
    write_csv(tmp_path / "csv", [[remap[r[0]], *r[1:]] for r in rows])
    with pytest.raises(InvalidValueError, match="median gap between distinct TIMESTAMPs") as info:
        list(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv")).scenarios())
    assert "1234.csv" in str(info.value) and needle in str(info.value)


def test_what_a_window_observes_does_not_depend_on_its_future(tmp_path: Path) -> None:
    # bend only the AGENT's future rows into a turn: its observed arrays, its heading at the
    # last observed step (the model's frame) and every model input stay byte-identical
    from teachers.data.view.features import FeatureConfig, scenario_features

    rows = track_rows()
    write_csv(tmp_path / "a", rows)
    by_step = sorted({r[0] for r in rows})
    turned = []
    for r in rows:
        k = by_step.index(r[0])
        if r[1] == AGENT and k >= 20:
            r = [r[0], r[1], r[2], r[3] - 0.01 * (k - 19) ** 2, r[4] + 0.05 * (k - 19) ** 2, r[5]]
        turned.append(r)
    write_csv(tmp_path / "b", turned)
    a, = list(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "a")).scenarios())
    b, = list(Argoverse1Adapter(Argoverse1Config(root=tmp_path / "b")).scenarios())
    m = a.history_steps
    assert not np.array_equal(a.xy_m[0, m:], b.xy_m[0, m:])
    for name in ("xy_m", "heading_rad", "velocity_mps", "valid"):
        assert getattr(a, name)[:, :m].tobytes() == getattr(b, name)[:, :m].tobytes(), name
    cfg = FeatureConfig(shift_steps=0)
    fa, fb = scenario_features(a, cfg), scenario_features(b, cfg)
    for key in ("agent_xy_m", "agent_valid", "agent_type", "lane_xy_m", "lane_valid",
                "origin_xy_m", "rotation_rad"):
        assert fa[key].tobytes() == fb[key].tobytes(), key


def test_a_file_name_that_is_not_utf8_is_a_named_error(tmp_path: Path) -> None:
    # bytes that are not UTF-8 in a file name: Python decodes them with surrogates, which the
    # shards (UTF-8 text) cannot store; the import names the file instead of a traceback
    write_csv(tmp_path / "csv", track_rows(), name=os.fsdecode(b"scene-\xff"))
    adapter = Argoverse1Adapter(Argoverse1Config(root=tmp_path / "csv"))
    with pytest.raises(InvalidValueError, match="not valid UTF-8") as info:
        convert(adapter, tmp_path / "out")
    assert "scene-\\udcff" in str(info.value)
    assert not (tmp_path / "out" / "manifest.json").exists()
