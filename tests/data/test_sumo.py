"""SUMO adapter: conversions, track splitting, window planning, faults, and a real simulation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cli.main import cli
from teachers.data.formats.shards import MANIFEST_NAME, load_scenarios
from teachers.data.geometry import wrap_angle_rad
from teachers.data.sources.base import convert
from teachers.data.sources.sumo.adapter import (
    TURNS,
    SumoAdapter,
    SumoConfig,
    Tracks,
    auto_demand_period,
    build_tracks,
    classify_turns,
    front_to_center,
    heading_to_sumo_angle,
    plan_windows,
    segment_starts,
    sumo_angle_to_heading,
)
from teachers.data.sources.sumo.network import (
    OSM_NETWORKS,
    SumoNetwork,
    osm_network_path,
    sumo_version,
)
from teachers.data.sources.sumo.simulation import (
    FCD_COLUMNS,
    FcdTable,
    fcd_from_table,
    parse_teleports,
    require_output,
    run_tool,
    sumo_binary,
)
from teachers.errors import (
    ConfigError,
    InvalidValueError,
    MissingColumnError,
    SimulationError,
    UnknownNetworkError,
)

# One short simulation shared by the integration tests: 60 s of traffic on the 5 x 5 grid.
SIM_CONFIG = SumoConfig(seed=3, duration_s=60.0, network="grid")
CLI_ARGS = ["data", "simulate", "--seed", "3", "--duration", "60", "--network", "grid"]


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SumoAdapter, Path]:
    """Shard set of SIM_CONFIG, the adapter that made it, and SUMO's kept files."""
    root = tmp_path_factory.mktemp("sumo")
    adapter = SumoAdapter(SIM_CONFIG, workdir=root / "sumo-files")
    convert(adapter, root / "shards", shard_size=200)
    return root / "shards", adapter, root / "sumo-files"


@pytest.fixture(scope="session")
def sim_scenarios(sim_run: tuple[Path, SumoAdapter, Path]) -> list:
    return load_scenarios(sim_run[0])


# ----------------------------------------------------------------------------- conversions

ANGLE_CASES = [
    # SUMO angle (deg clockwise from north) -> heading (rad CCW from +x)
    (0.0, math.pi / 2),
    (90.0, 0.0),
    (180.0, -math.pi / 2),
    (270.0, -math.pi),  # pi wraps to -pi
    (45.0, math.pi / 4),
    (315.0, 3 * math.pi / 4),
]


@pytest.mark.parametrize(("angle_deg", "heading_rad"), ANGLE_CASES,
                         ids=["north", "east", "south", "west", "north-east", "north-west"])
def test_sumo_angle_to_heading(angle_deg: float, heading_rad: float) -> None:
    assert sumo_angle_to_heading(np.array([angle_deg]))[0] == pytest.approx(heading_rad)


CENTER_CASES = [
    # front bumper, SUMO angle, length -> centre
    ((10.0, 20.0), 0.0, 4.5, (10.0, 17.75)),    # driving north: centre half a length south
    ((10.0, 20.0), 90.0, 4.0, (8.0, 20.0)),     # east: centre to the west
    ((0.0, 0.0), 180.0, 12.0, (0.0, 6.0)),      # south: centre to the north
    ((3.0, 3.0), 45.0, 2.0 * math.sqrt(2), (2.0, 2.0)),
]


@pytest.mark.parametrize(("front", "angle_deg", "length_m", "center"), CENTER_CASES,
                         ids=["north", "east", "south", "north-east"])
def test_front_to_center(front: tuple[float, float], angle_deg: float, length_m: float,
                         center: tuple[float, float]) -> None:
    heading = sumo_angle_to_heading(np.array([angle_deg]))
    got = front_to_center(np.array([front]), heading, np.array([length_m]))
    np.testing.assert_allclose(got[0], center, atol=1e-9)


def test_north_vehicle_hand_checked() -> None:
    """A vehicle driving north with angle 0 has heading pi/2, centre half a length behind."""
    table = _fcd_table({"timestep_time": [0.0, 0.1], "vehicle_id": ["v", "v"],
                        "vehicle_x": [5.0, 5.0], "vehicle_y": [100.0, 101.0],
                        "vehicle_angle": [0.0, 0.0], "vehicle_speed": [10.0, 10.0],
                        "vehicle_type": ["car", "car"], "vehicle_lane": ["e_0", "e_0"]})
    tracks = build_tracks(fcd_from_table(table, "hand"))
    np.testing.assert_allclose(tracks.heading_rad, [math.pi / 2] * 2)
    np.testing.assert_allclose(tracks.xy_m, [[5.0, 100.0 - 2.25], [5.0, 101.0 - 2.25]])
    np.testing.assert_allclose(tracks.velocity_mps, [[0.0, 10.0]] * 2, atol=1e-9)


@given(st.floats(0.0, 359.999, allow_nan=False))
def test_angle_round_trip(angle_deg: float) -> None:
    back = heading_to_sumo_angle(sumo_angle_to_heading(np.array([angle_deg])))[0]
    assert min(abs(back - angle_deg), 360.0 - abs(back - angle_deg)) < 1e-9


@given(st.floats(-10.0, 10.0, allow_nan=False))
def test_heading_round_trip(heading_rad: float) -> None:
    back = sumo_angle_to_heading(heading_to_sumo_angle(np.array([heading_rad])))[0]
    assert abs(wrap_angle_rad(np.array([back - heading_rad]))[0]) < 1e-9
    assert -math.pi <= back < math.pi


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(0.0, 360.0),
       st.floats(0.5, 20.0))
def test_center_is_half_a_length_behind(x: float, y: float, angle_deg: float,
                                        length_m: float) -> None:
    heading = sumo_angle_to_heading(np.array([angle_deg]))
    center = front_to_center(np.array([[x, y]]), heading, np.array([length_m]))[0]
    assert math.hypot(center[0] - x, center[1] - y) == pytest.approx(length_m / 2, abs=1e-6)
    forward = np.array([math.cos(heading[0]), math.sin(heading[0])])
    np.testing.assert_allclose(center + forward * length_m / 2, [x, y], atol=1e-6)


TURN_CASES = [(0.0, "straight"), (0.3, "straight"), (math.pi / 2, "left"),
              (-math.pi / 2, "right"), (math.pi, "uturn"), (2 * math.pi + 0.1, "straight")]


@pytest.mark.parametrize(("change", "label"), TURN_CASES,
                         ids=["none", "slight", "left", "right", "uturn", "wrapped"])
def test_classify_turns(change: float, label: str) -> None:
    assert TURNS[int(classify_turns(np.array([change]))[0])] == label


def test_auto_demand_is_moderate() -> None:
    period = auto_demand_period(16000.0, 680.0, 5.0)
    assert 0.5 < period < 1.0
    assert auto_demand_period(1e9, 1.0, 5.0) == 0.05  # clipped


# ----------------------------------------------------------------------------- track splitting


def _fcd_table(columns: dict[str, list]) -> pa.Table:
    return pa.table(columns)


def test_segment_starts_hand_built() -> None:
    vehicle = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1])
    step = np.array([0, 1, 2, 5, 6, 0, 1, 2, 3])  # vehicle 0 has a gap after step 2
    xy = np.array([[0, 0], [1, 0], [2, 0], [5, 0], [6, 0],
                   [0, 9], [1, 9], [60, 9], [61, 9]], float)  # vehicle 1 jumps 59 m at step 2
    starts = segment_starts(vehicle, step, xy, max_jump_m=10.0)
    assert starts.tolist() == [True, False, False, True, False, True, False, True, False]


def test_build_tracks_splits_teleports() -> None:
    # Time-major like SUMO's output; vehicle "a" teleports (missing 0.3..0.4), "b" does not.
    rows = [(0.0, "a", 0.0), (0.0, "b", 50.0), (0.1, "a", 1.0), (0.1, "b", 51.0),
            (0.2, "a", 2.0), (0.2, "b", 52.0), (0.5, "a", 5.0), (0.6, "a", 6.0)]
    table = _fcd_table({
        "timestep_time": [r[0] for r in rows], "vehicle_id": [r[1] for r in rows],
        "vehicle_x": [r[2] for r in rows], "vehicle_y": [0.0] * len(rows),
        "vehicle_angle": [90.0] * len(rows), "vehicle_speed": [10.0] * len(rows),
        "vehicle_type": ["truck" if r[1] == "b" else "car" for r in rows],
        "vehicle_lane": ["e_0"] * len(rows)})
    tracks = build_tracks(fcd_from_table(table, "hand"))
    assert tracks.track_ids == ["a", "a~1", "b"]
    assert tracks.vehicle_ids == ["a", "a", "b"]
    assert tracks.object_types == ["vehicle", "vehicle", "truck"]
    assert tracks.first_step.tolist() == [0, 5, 0]
    assert tracks.length.tolist() == [3, 2, 3]
    # Driving east: the centre is half a length (car 4.5 m, truck 7.5 m) west of the bumper.
    np.testing.assert_allclose(tracks.xy_m[:, 0], [-2.25, -1.25, -0.25, 2.75, 3.75,
                                                  46.25, 47.25, 48.25])


def _straight_tracks(lanes_per_row: list[str], length: int) -> Tracks:
    """One track of ``length`` steps heading east, on the given lane per step."""
    heading = np.zeros(length)
    names = sorted(set(lanes_per_row))
    return Tracks(
        row_start=np.array([0]), first_step=np.array([0]), length=np.array([length]),
        track_ids=["t"], vehicle_ids=["t"], object_types=["vehicle"],
        xy_m=np.stack([np.arange(length, dtype=float), np.zeros(length)], axis=1),
        heading_rad=heading, velocity_mps=np.zeros((length, 2)),
        lane=np.array([names.index(n) for n in lanes_per_row]), lane_names=names)


def test_plan_windows_junctions() -> None:
    cfg = SumoConfig(duration_s=100.0, history_steps=2, future_steps=3, extra_steps=1,
                     stride_steps=2, non_junction_fraction=0.0)
    # Window = 6 steps; the track enters junction lane ":J_0_0" at step 9 only.
    lanes = ["a_0"] * 9 + [":J_0_0"] + ["b_0"] * 10
    plan = plan_windows(_straight_tracks(lanes, 20), cfg)
    assert plan.num_candidates == 8  # starts 0, 2, .., 14
    # Future steps of a window starting at s are s+2 .. s+4; the edge may also change.
    assert plan.start_step.tolist() == [6, 8]
    assert plan.crosses_junction.all()
    keep_all = plan_windows(_straight_tracks(lanes, 20),
                            SumoConfig(duration_s=100.0, history_steps=2, future_steps=3,
                                       extra_steps=1, stride_steps=2, non_junction_fraction=1.0))
    assert keep_all.start_step.tolist() == [0, 2, 4, 6, 8, 10, 12, 14]
    assert keep_all.crosses_junction.tolist() == [False] * 3 + [True] * 2 + [False] * 3


# ----------------------------------------------------------------------------- bad input


CONFIG_ERRORS = [
    ({"network": "atlantis"}, UnknownNetworkError, "grid"),
    ({"network": "osm:atlantis"}, UnknownNetworkError, "osm:ingolstadt"),
    ({"duration_s": 0.0}, ConfigError, "duration_s"),
    ({"duration_s": 1.0}, ConfigError, "one window"),
    ({"non_junction_fraction": 1.5}, ConfigError, "[0, 1]"),
    ({"stride_steps": 0}, ConfigError, "stride_steps"),
    ({"history_steps": 1}, ConfigError, "history_steps"),
    ({"lane_radius_m": float("inf")}, ConfigError, "lane_radius_m"),
    ({"demand_period_s": -1.0}, ConfigError, "demand_period_s"),
]


@pytest.mark.parametrize(("kwargs", "error", "expected"), CONFIG_ERRORS,
                         ids=["network", "osm-network", "zero-duration", "short-duration",
                              "fraction", "stride", "history-1", "radius-inf", "period"])
def test_config_errors(kwargs: dict, error: type[Exception], expected: str) -> None:
    with pytest.raises(error, match=expected.replace("[", r"\[").replace("]", r"\]")):
        SumoConfig(**kwargs)


def _good_fcd_columns() -> dict[str, list]:
    return {"timestep_time": [0.0, 0.1], "vehicle_id": ["v", "v"], "vehicle_x": [0.0, 1.0],
            "vehicle_y": [0.0, 0.0], "vehicle_angle": [90.0, 90.0],
            "vehicle_speed": [10.0, 10.0], "vehicle_type": ["car", "car"],
            "vehicle_lane": ["e_0", "e_0"]}


def test_fcd_missing_column_named() -> None:
    columns = _good_fcd_columns()
    del columns["vehicle_angle"]
    with pytest.raises(MissingColumnError, match="vehicle_angle"):
        fcd_from_table(_fcd_table(columns), "fcd.parquet")


@pytest.mark.parametrize("column", ["vehicle_x", "vehicle_angle", "timestep_time"])
def test_fcd_nan_named(column: str) -> None:
    columns = _good_fcd_columns()
    columns[column] = [columns[column][0], float("nan")]
    with pytest.raises(InvalidValueError, match=f"fcd.parquet: FCD column {column}"):
        fcd_from_table(_fcd_table(columns), "fcd.parquet")


def test_fcd_empty_steps_dropped_unknown_type_named() -> None:
    columns = _good_fcd_columns()
    columns = {k: [*v, None] if k != "timestep_time" else [*v, 0.2] for k, v in columns.items()}
    fcd = fcd_from_table(_fcd_table(columns), "fcd.parquet")
    assert fcd.num_rows == 2
    bad = FcdTable(step=fcd.step, vehicle=fcd.vehicle, front_xy_m=fcd.front_xy_m,
                   angle_deg=fcd.angle_deg, speed_mps=fcd.speed_mps, type_index=fcd.type_index,
                   lane=fcd.lane, vehicle_names=fcd.vehicle_names, type_names=["tram"],
                   lane_names=fcd.lane_names)
    with pytest.raises(InvalidValueError, match="tram"):
        build_tracks(bad, where="fcd.parquet")


def test_sumo_failure_names_command_and_stderr(tmp_path: Path) -> None:
    cmd = [str(sumo_binary("sumo")), "--net-file", str(tmp_path / "missing.net.xml")]
    with pytest.raises(SimulationError, match=r"sumo exited with status \d+: `.*missing\.net"
                                              r"\.xml`; stderr tail:\n.*missing\.net\.xml"):
        run_tool(cmd, tmp_path, "sumo")
    with pytest.raises(SimulationError, match="wrote no fcd.parquet"):
        require_output(tmp_path / "fcd.parquet", cmd, tmp_path, "sumo")


TELEPORT_CASES = [
    ("Vehicles:\n Inserted: 12\n Running: 3\n", 0),
    ("Vehicles:\n Inserted: 1371 (Loaded: 2001)\n Teleports: 203 (Jam: 19, Yield: 181)\n", 203),
]


@pytest.mark.parametrize(("stdout", "teleports"), TELEPORT_CASES, ids=["none", "some"])
def test_parse_teleports(stdout: str, teleports: int) -> None:
    assert parse_teleports(stdout) == teleports


def test_parse_teleports_needs_statistics() -> None:
    with pytest.raises(SimulationError, match="Inserted"):
        parse_teleports("Simulation ended at time: 60.00\n")


# ----------------------------------------------------------------------------- networks


@pytest.mark.parametrize("name", sorted(OSM_NETWORKS))
def test_shipped_osm_networks_load(name: str) -> None:
    lanes = SumoNetwork.from_net_file(osm_network_path(name)).lanes
    assert lanes.num_lanes > 50
    assert lanes.is_intersection.any() and not lanes.is_intersection.all()


def test_lane_index_of_grid(sim_run: tuple[Path, SumoAdapter, Path]) -> None:
    lanes = SumoNetwork.from_net_file(sim_run[2] / "network.net.xml").lanes.lane_map()
    names = lanes.source_lane_ids
    assert names == sorted(names) and lanes.lane_ids.tolist() == list(range(len(names)))
    ids = {name: i for i, name in enumerate(names)}
    # Two lanes per edge: lane 1 is left of lane 0.
    assert lanes.left_neighbor[ids["A0A1_0"]] == ids["A0A1_1"]
    assert lanes.right_neighbor[ids["A0A1_1"]] == ids["A0A1_0"]
    assert lanes.left_neighbor[ids["A0A1_1"]] == -1
    # Leaving A0A1 at junction A1 goes through internal lanes, which lead to normal lanes.
    succ = [names[s] for s in lanes.successors[ids["A0A1_0"]]]
    assert succ and all(name.startswith(":A1_") for name in succ)
    assert all(lanes.is_intersection[ids[name]] for name in succ)
    after = {names[s] for name in succ for s in lanes.successors[ids[name]]}
    assert after and not any(name.startswith(":") for name in after)
    assert ids["A0A1_0"] in lanes.predecessors[ids[succ[0]]]


# ----------------------------------------------------------------------------- simulation


def _distance_to_polyline(line: np.ndarray, point: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.hypot(*(a + t[:, None] * ab - point).T).min())


def test_simulation_windows(sim_run: tuple[Path, SumoAdapter, Path], sim_scenarios: list) -> None:
    _, adapter, _ = sim_run
    stats = adapter.stats
    assert stats.inserted > 20
    assert stats.teleports >= 0
    assert len(sim_scenarios) == stats.windows > 100
    cfg = SIM_CONFIG
    for sc in sim_scenarios:
        assert sc.dataset == "sumo" and sc.source_file == "sumo:grid"
        vehicle, start = sc.source_ids["vehicle"], sc.source_ids["start_step"]
        assert sc.scenario_id == f"sumo-3/{vehicle}/{start}"
        assert start % cfg.stride_steps == 0
        assert sc.num_steps == 55 and sc.history_steps == 20 and sc.future_steps == 30
        assert sc.valid[sc.focal_index].all()
        assert sc.valid[:, :20].any(axis=1).all()  # every agent observed in the history
        assert sc.source_ids["turn"] in TURNS
        last = sc.xy_m[sc.focal_index, 19]
        for line in sc.lanes.centerlines_m:  # every lane comes within the radius (+ spacing)
            assert _distance_to_polyline(line, last) <= cfg.lane_radius_m + 2.0
        assert set(np.concatenate(sc.lanes.successors + [np.zeros(0, np.int64)]).tolist()) <= \
            set(sc.lanes.lane_ids.tolist())
    junction = [sc for sc in sim_scenarios if sc.source_ids["crosses_junction"]]
    assert len(junction) / len(sim_scenarios) == pytest.approx(stats.junction_fraction)
    assert stats.junction_fraction > 0.3
    assert {sc.source_ids["turn"] for sc in junction} >= {"straight", "left", "right"}
    assert any(sc.lanes.is_intersection.any() for sc in junction)


def test_tracks_follow_lanes(sim_scenarios: list) -> None:
    """Centres (not bumpers) lie on the lane centrelines; heading matches the motion."""
    sc = next(s for s in sim_scenarios if np.linalg.norm(s.velocity_mps[0, 0]) > 5.0)
    step = np.diff(sc.xy_m[0, :2], axis=0)[0]
    motion = math.atan2(step[1], step[0])
    assert abs(wrap_angle_rad(np.array([motion - sc.heading_rad[0, 0]]))[0]) < 0.1
    dist = min(_distance_to_polyline(line, sc.xy_m[0, 0]) for line in sc.lanes.centerlines_m)
    assert dist < 0.5


def test_fingerprints(sim_run: tuple[Path, SumoAdapter, Path]) -> None:
    prints = sim_run[1].input_fingerprints()
    assert prints["seed"] == "3"
    assert prints["sumo_version"] == sumo_version() and "1." in prints["sumo_version"]
    assert sim_run[1].input_files() == []
    manifest = json.loads((sim_run[0] / MANIFEST_NAME).read_text())
    assert manifest["inputs"] == prints
    assert manifest["config"]["network"] == "grid"


def test_cli_same_seed_identical_bytes(sim_run: tuple[Path, SumoAdapter, Path],
                                       tmp_path: Path) -> None:
    out = tmp_path / "again"
    result = CliRunner().invoke(cli, [*CLI_ARGS, "--out", str(out), "--shard-size", "200"])
    assert result.exit_code == 0, result.output
    assert "junction fraction" in result.output
    first = sorted(p.name for p in sim_run[0].iterdir())
    assert sorted(p.name for p in out.iterdir()) == first
    for name in first:
        assert (out / name).read_bytes() == (sim_run[0] / name).read_bytes(), name
    again = CliRunner().invoke(cli, [*CLI_ARGS, "--out", str(out), "--shard-size", "200"])
    assert again.exit_code == 0 and "up to date" in again.output


def test_cli_other_seed_own_net_file(sim_run: tuple[Path, SumoAdapter, Path],
                                     tmp_path: Path) -> None:
    net = sim_run[2] / "network.net.xml"
    args = ["data", "simulate", "--seed", "4", "--duration", "20", "--net-file", str(net),
            "--out", str(tmp_path)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    scenarios = load_scenarios(tmp_path)
    assert scenarios and all(sc.scenario_id.startswith("sumo-4/") for sc in scenarios)
    assert {sc.source_file for sc in scenarios} == {"sumo:file:network.net.xml"}
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    assert manifest["inputs"]["seed"] == "4" and len(manifest["inputs"]["net_file"]) == 64
    both = CliRunner().invoke(cli, [*args, "--network", "spider"])
    assert both.exit_code == 2 and "exclude each other" in both.output


CLI_ERRORS = [
    (["--network", "atlantis"], "osm:berlin-adlershof"),
    (["--duration", "0"], "--duration"),
    (["--duration", "2"], "one window"),
    (["--stride", "0"], "--stride"),
]


@pytest.mark.parametrize(("args", "expected"), CLI_ERRORS,
                         ids=["network", "zero-duration", "short-duration", "stride"])
def test_cli_rejects_bad_options(args: list[str], expected: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["data", "simulate", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    assert expected in result.output
    assert not (tmp_path / MANIFEST_NAME).exists()


@settings(deadline=None, max_examples=20)
@given(st.permutations(list(range(6))))
def test_tracks_independent_of_fcd_row_order(order: list[int]) -> None:
    """Tracks (and so windows) do not depend on the order SUMO wrote the rows in."""
    rows = [(t / 10, v, float(t) + (0 if v == "a" else 30)) for t in range(3) for v in "ab"]
    rows = [rows[i] for i in order]
    table = _fcd_table({
        "timestep_time": [r[0] for r in rows], "vehicle_id": [r[1] for r in rows],
        "vehicle_x": [r[2] for r in rows], "vehicle_y": [0.0] * 6,
        "vehicle_angle": [90.0] * 6, "vehicle_speed": [10.0] * 6,
        "vehicle_type": ["car"] * 6, "vehicle_lane": ["e_0"] * 6})
    tracks = build_tracks(fcd_from_table(table, "hand"))
    assert sorted(tracks.track_ids) == ["a", "b"]
    a = tracks.track_ids.index("a")
    rows_a = slice(int(tracks.row_start[a]), int(tracks.row_start[a] + tracks.length[a]))
    np.testing.assert_allclose(tracks.xy_m[rows_a, 0], [-2.25, -1.25, -0.25])


def test_fcd_columns_documented() -> None:
    assert set(FCD_COLUMNS) == set(_good_fcd_columns())


def test_observed_steps_do_not_depend_on_later_rows() -> None:
    # the same vehicle, its rows after 0.4 s changed (faster, turning): every array of the
    # steps up to 0.4 s is byte-identical, since each step is SUMO's own recorded state
    def table(bend: bool) -> pa.Table:
        times = [round(0.1 * k, 1) for k in range(10)]
        x = [float(k) + (0.3 * (k - 4) ** 2 if bend and k > 4 else 0.0) for k in range(10)]
        angle = [90.0 + (10.0 * (k - 4) if bend and k > 4 else 0.0) for k in range(10)]
        speed = [10.0 + (5.0 if bend and k > 4 else 0.0) for k in range(10)]
        return _fcd_table({"timestep_time": times, "vehicle_id": ["a"] * 10,
                           "vehicle_x": x, "vehicle_y": [0.0] * 10, "vehicle_angle": angle,
                           "vehicle_speed": speed, "vehicle_type": ["car"] * 10,
                           "vehicle_lane": ["e_0"] * 10})
    a = build_tracks(fcd_from_table(table(False), "a"))
    b = build_tracks(fcd_from_table(table(True), "b"))
    assert not np.array_equal(a.xy_m[5:], b.xy_m[5:])
    for name in ("xy_m", "heading_rad", "velocity_mps", "lane"):
        assert getattr(a, name)[:5].tobytes() == getattr(b, name)[:5].tobytes(), name
