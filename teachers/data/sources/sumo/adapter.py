"""Simulated traffic from Eclipse SUMO as scenarios: the embedded default dataset.

:class:`SumoAdapter` runs one seeded simulation (network, random demand, IDM car following at a
0.1 s step, smooth lane changes; see :mod:`teachers.data.sources.sumo.simulation`), turns SUMO's
floating-car
data into vehicle tracks and cuts forecasting windows from them:

* FCD positions are front bumpers and angles are degrees clockwise from north; tracks hold the
  vehicle's centre (half a length behind the bumper along the heading) and the heading in
  radians counter-clockwise from +x (:func:`sumo_angle_to_heading`, :func:`front_to_center`).
* A vehicle that disappears (a teleport out of a jam) or jumps is split into several tracks
  (:func:`segment_starts`); the second piece of vehicle ``42`` is track ``42~1``.
* Windows (:class:`~teachers.data.sources.base.WindowConfig`) are ``M + T + extra_steps`` steps long
  and start at multiples of ``stride_steps``; the focal vehicle is observed over the whole
  window; other vehicles observed at least once in the history and within ``agent_radius_m``
  of the focal vehicle are included; lanes within ``lane_radius_m`` of the focal vehicle's
  last observed position are kept, references to cropped-out lanes removed.
* Windows whose future crosses a junction (the focal vehicle enters an internal lane or changes
  edge) are all kept, a ``non_junction_fraction`` of the others (:func:`plan_windows`), so that
  futures are multi-modal. ``source_ids`` records ``crosses_junction`` and ``turn``
  (left / straight / right / uturn, from the heading change over the future).

Scenario ids are ``sumo-<seed>/<vehicle>/<start step>``; the same seed and config give
byte-identical shards.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.data.formats.shards import config_hash, file_sha256
from teachers.data.geometry import (
    heading_unit_vector,
    segment_lengths_m,
    velocity_from_speed,
    wrap_angle_rad,
)
from teachers.data.sources.base import SourceAdapter, WindowConfig
from teachers.data.sources.sumo.network import (
    SumoNetwork,
    check_network_name,
    lane_edge_names,
    sumo_version,
)
from teachers.data.sources.sumo.simulation import (
    STEP_LENGTH_S,
    VEHICLE_TYPES,
    FcdTable,
    VehicleType,
    build_network,
    read_fcd,
    route_demand,
    run_sumo,
)
from teachers.data.view.lanes import LaneGraph
from teachers.errors import ConfigError, EmptyInputError, InvalidValueError

#: Sample rate of every SUMO scenario.
SAMPLE_RATE_HZ = 1.0 / STEP_LENGTH_S
#: A track is split where its front bumper moves farther than this in one step (a teleport).
MAX_STEP_JUMP_M = 10.0
#: Turn labels; a heading change within +-30 degrees is straight, beyond +-150 a u-turn.
TURNS: tuple[str, ...] = ("straight", "left", "right", "uturn")
_STRAIGHT_RAD = math.radians(30.0)
_UTURN_RAD = math.radians(150.0)
#: Mean speed assumed when sizing the automatic demand (urban driving including stops).
_AUTO_DEMAND_SPEED_MPS = 8.0


@dataclass(frozen=True)
class SumoConfig(WindowConfig):
    """Everything that changes the simulated scenarios: the window settings plus the simulation.

    Attributes:
        seed: Seed of netgenerate, randomTrips, duarouter and sumo.
        duration_s: Simulated seconds (departures happen in ``[0, duration_s)``), at least one
            window.
        network: ``grid``, ``spider``, ``random`` or ``osm:<name>``
            (see :data:`teachers.data.sources.sumo.network.OSM_NETWORKS`); ignored with
            ``net_file``.
        net_file: A user's own ``.net.xml`` (path as given), or None.
        lanechange_duration_s: Duration of a lane change (SUMO ``--lanechange.duration``);
            0 makes lane changes instantaneous jumps.
        demand_period_s: Mean seconds between departures; None sizes it to the network so that
            about ``traffic_density_per_km`` vehicles drive per lane kilometre.
        traffic_density_per_km: Target vehicles per lane kilometre of the automatic demand
            (moderate: jammed traffic gridlocks and teleports).
        agent_radius_m: Other vehicles farther than this from the focal vehicle's last
            observed position (at their own last observed history step) are dropped.
        non_junction_fraction: Fraction of the windows whose future crosses no junction that
            are kept (every junction window is kept).
    """

    seed: int = 0
    duration_s: float = 300.0
    network: str = "grid"
    net_file: str | None = None
    lanechange_duration_s: float = 2.0
    demand_period_s: float | None = None
    traffic_density_per_km: float = 5.0
    agent_radius_m: float = 80.0
    non_junction_fraction: float = 0.25

    def __post_init__(self) -> None:
        """Check the window settings, the network name and every simulation setting.

        Raises:
            ConfigError: A setting is out of range.
            UnknownNetworkError: ``network`` is not one this package can make.
        """
        super().__post_init__()
        if self.net_file is None:
            check_network_name(self.network)
        checks = {
            "duration_s": self.duration_s >= self.window_steps * STEP_LENGTH_S,
            "lanechange_duration_s": self.lanechange_duration_s >= 0,
            "demand_period_s": self.demand_period_s is None or self.demand_period_s > 0,
            "traffic_density_per_km": self.traffic_density_per_km > 0,
            "agent_radius_m": self.agent_radius_m > 0,
            "non_junction_fraction": 0.0 <= self.non_junction_fraction <= 1.0,
        }
        expected = {
            "duration_s": f">= one window ({self.window_steps} steps = "
                          f"{self.window_steps * STEP_LENGTH_S:g} s)",
            "non_junction_fraction": "in [0, 1]",
            "demand_period_s": "> 0 or None (automatic)",
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"SumoConfig.{name}={getattr(self, name)!r}, expected "
                                  f"{expected.get(name, '> 0' if name.endswith('_m') else '>= 0')}")

    @property
    def network_label(self) -> str:
        """``file:<name>`` for a user's network, else the network name."""
        return f"file:{Path(self.net_file).name}" if self.net_file else self.network

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable dict of the fields.

        ``stride_steps`` keeps its earlier key ``stride``: the config hash of every SUMO shard
        set made so far is over these keys.
        """
        values = asdict(self)
        values["stride"] = values.pop("stride_steps")
        return values


@dataclass
class SimulationStats:
    """Counts of one simulation and its windows (filled while the adapter runs).

    Attributes:
        simulated_s: Simulated seconds.
        demand_period_s: Mean seconds between departures used.
        inserted: Vehicles SUMO inserted.
        teleports: Teleports SUMO reported.
        tracks: Tracks after splitting at gaps and jumps.
        track_splits: Extra tracks made by splitting.
        sumo_wall_s: Wall seconds of the sumo run alone.
        candidate_windows: Windows with the focal vehicle observed throughout.
        windows: Windows kept.
        junction_windows: Kept windows whose future crosses a junction.
        turns: Kept windows per turn label.
    """

    simulated_s: float = 0.0
    demand_period_s: float = 0.0
    inserted: int = 0
    teleports: int = 0
    tracks: int = 0
    track_splits: int = 0
    sumo_wall_s: float = 0.0
    candidate_windows: int = 0
    windows: int = 0
    junction_windows: int = 0
    turns: dict[str, int] = field(default_factory=dict)

    @property
    def junction_fraction(self) -> float:
        """Share of kept windows whose future crosses a junction."""
        return self.junction_windows / self.windows if self.windows else 0.0


# ----------------------------------------------------------------------------- pure conversions


def sumo_angle_to_heading(angle_deg: np.ndarray) -> np.ndarray:
    """SUMO angle (degrees clockwise from north) -> heading (radians CCW from +x, [-pi, pi))."""
    return wrap_angle_rad(np.pi / 2.0 - np.deg2rad(np.asarray(angle_deg, np.float64)))


def heading_to_sumo_angle(heading_rad: np.ndarray) -> np.ndarray:
    """Heading (radians CCW from +x) -> SUMO angle (degrees clockwise from north, [0, 360))."""
    return np.mod(90.0 - np.rad2deg(np.asarray(heading_rad, np.float64)), 360.0)


def front_to_center(front_xy_m: np.ndarray, heading_rad: np.ndarray,
                    length_m: np.ndarray) -> np.ndarray:
    """Vehicle centres from front-bumper positions.

    Args:
        front_xy_m: ``[R, 2]`` front-bumper positions.
        heading_rad: ``[R]`` headings, CCW from +x.
        length_m: ``[R]`` vehicle lengths.

    Returns:
        ``[R, 2]`` centres, half a length behind the bumper along the heading.
    """
    half = 0.5 * np.asarray(length_m, np.float64)
    return np.asarray(front_xy_m, np.float64) - half[..., None] * heading_unit_vector(heading_rad)


def segment_starts(vehicle: np.ndarray, step: np.ndarray, front_xy_m: np.ndarray,
                   max_jump_m: float = MAX_STEP_JUMP_M) -> np.ndarray:
    """Rows that start a new track, for rows sorted by (vehicle, step).

    A track starts at each vehicle's first row, after a gap of missing steps (SUMO removes a
    teleporting vehicle from the network) and after a jump longer than ``max_jump_m``.

    Args:
        vehicle: ``[R]`` vehicle index per row.
        step: ``[R]`` step per row.
        front_xy_m: ``[R, 2]`` positions.
        max_jump_m: Longest plausible move in one step.

    Returns:
        ``[R]`` bool.
    """
    starts = np.ones(len(step), bool)
    if len(step) > 1:
        jump = segment_lengths_m(front_xy_m)
        starts[1:] = (vehicle[1:] != vehicle[:-1]) | (step[1:] != step[:-1] + 1) | (
            jump > max_jump_m)
    return starts


def classify_turns(heading_change_rad: np.ndarray) -> np.ndarray:
    """Turn label index into :data:`TURNS` per heading change (CCW positive: left)."""
    change = wrap_angle_rad(heading_change_rad)
    labels = np.zeros(change.shape, np.int64)
    labels[change > _STRAIGHT_RAD] = TURNS.index("left")
    labels[change < -_STRAIGHT_RAD] = TURNS.index("right")
    labels[np.abs(change) > _UTURN_RAD] = TURNS.index("uturn")
    return labels


def auto_demand_period(total_lane_length_m: float, diagonal_m: float,
                       density_per_km: float) -> float:
    """Mean seconds between departures that keep ~``density_per_km`` vehicles per lane-km.

    Vehicles on the road = departure rate x mean trip time; trips are taken to cross about
    0.7 of the network's diagonal at :data:`_AUTO_DEMAND_SPEED_MPS`.
    """
    trip_s = max(10.0, 0.7 * diagonal_m / _AUTO_DEMAND_SPEED_MPS)
    vehicles = max(1.0, density_per_km * total_lane_length_m / 1000.0)
    return float(np.clip(trip_s / vehicles, 0.05, 60.0))


# ----------------------------------------------------------------------------- tracks


@dataclass(frozen=True, eq=False)
class Tracks:
    """Vehicle tracks, ``K`` tracks over ``R`` rows sorted by (track, step), steps consecutive.

    Attributes:
        row_start: ``[K]`` int64 first row of each track.
        first_step: ``[K]`` int64 step of that row.
        length: ``[K]`` int64 rows (steps) of each track.
        track_ids: ``K`` ids: the vehicle id, ``<vehicle>~<k>`` for the k-th piece after a split.
        vehicle_ids: ``K`` SUMO vehicle ids.
        object_types: ``K`` object types.
        xy_m: ``[R, 2]`` float64 vehicle centres.
        heading_rad: ``[R]`` float64, CCW from +x.
        velocity_mps: ``[R, 2]`` float64.
        lane: ``[R]`` int64 index into ``lane_names``.
        lane_names: SUMO lane ids.
    """

    row_start: np.ndarray
    first_step: np.ndarray
    length: np.ndarray
    track_ids: list[str]
    vehicle_ids: list[str]
    object_types: list[str]
    xy_m: np.ndarray
    heading_rad: np.ndarray
    velocity_mps: np.ndarray
    lane: np.ndarray
    lane_names: list[str]

    @property
    def num_tracks(self) -> int:
        """Number of tracks K."""
        return int(self.row_start.shape[0])


def build_tracks(fcd: FcdTable, vehicle_types: tuple[VehicleType, ...] = VEHICLE_TYPES,
                 where: str = "<fcd>") -> Tracks:
    """Tracks of vehicle centres from SUMO's FCD, split at gaps and jumps.

    Args:
        fcd: Floating-car data.
        vehicle_types: The types the demand used (their lengths place the centres).
        where: The FCD file, for messages.

    Raises:
        InvalidValueError: A row has a vehicle type not in ``vehicle_types``.
    """
    by_id = {t.type_id: t for t in vehicle_types}
    unknown = sorted(set(fcd.type_names) - set(by_id))
    if unknown:
        raise InvalidValueError(f"{where}: FCD has vehicle types {unknown}; expected only "
                                f"{sorted(by_id)}")
    type_length = np.array([by_id[name].length_m for name in fcd.type_names], np.float64)
    type_object = [by_id[name].object_type for name in fcd.type_names]
    order = np.lexsort((fcd.step, fcd.vehicle))
    vehicle, step = fcd.vehicle[order], fcd.step[order]
    front = fcd.front_xy_m[order]
    heading = sumo_angle_to_heading(fcd.angle_deg[order])
    speed = fcd.speed_mps[order]
    type_index = fcd.type_index[order]
    starts = segment_starts(vehicle, step, front)
    row_start = np.flatnonzero(starts).astype(np.int64)
    length = np.diff(np.append(row_start, len(step))).astype(np.int64)
    track_vehicle = vehicle[row_start]
    # Piece number of each track within its vehicle: 0 for the first, then 1, 2, ...
    new_vehicle = np.ones(len(row_start), bool)
    new_vehicle[1:] = track_vehicle[1:] != track_vehicle[:-1]
    first_of_vehicle = np.maximum.accumulate(np.where(new_vehicle, np.arange(len(row_start)), 0))
    piece = np.arange(len(row_start)) - first_of_vehicle
    names = [fcd.vehicle_names[v] for v in track_vehicle.tolist()]
    track_ids = [name if k == 0 else f"{name}~{k}" for name, k in zip(names, piece.tolist(),
                                                                        strict=True)]
    return Tracks(
        row_start=row_start,
        first_step=step[row_start],
        length=length,
        track_ids=track_ids,
        vehicle_ids=names,
        object_types=[type_object[t] for t in type_index[row_start].tolist()],
        xy_m=front_to_center(front, heading, type_length[type_index]),
        heading_rad=heading,
        velocity_mps=velocity_from_speed(speed, heading),
        lane=fcd.lane[order],
        lane_names=fcd.lane_names,
    )


# ----------------------------------------------------------------------------- windows


@dataclass(frozen=True, eq=False)
class WindowPlan:
    """The windows to cut, ``S`` of them, sorted by (start step, track).

    Attributes:
        track: ``[S]`` int64 focal track index.
        start_step: ``[S]`` int64 first step of the window.
        crosses_junction: ``[S]`` bool, the future enters a junction or another edge.
        turn: ``[S]`` int64 index into :data:`TURNS`.
        num_candidates: Windows before dropping non-junction ones.
    """

    track: np.ndarray
    start_step: np.ndarray
    crosses_junction: np.ndarray
    turn: np.ndarray
    num_candidates: int

    @property
    def num_windows(self) -> int:
        """Number of windows S."""
        return int(self.track.shape[0])


def plan_windows(tracks: Tracks, cfg: SumoConfig) -> WindowPlan:
    """Every window with the focal vehicle observed throughout; junction windows all kept.

    The kept fraction of non-junction windows is drawn from a generator seeded with
    ``cfg.seed``, in a fixed order, so the plan is deterministic.
    """
    window, stride = cfg.window_steps, cfg.stride_steps
    first = -(-tracks.first_step // stride) * stride  # first multiple of stride in each track
    last = tracks.first_step + tracks.length - window
    count = np.where(last >= first, (last - first) // stride + 1, 0)
    track = np.repeat(np.arange(tracks.num_tracks, dtype=np.int64), count)
    offset = np.arange(int(count.sum()), dtype=np.int64) - np.repeat(np.cumsum(count) - count,
                                                                      count)
    start = first[track] + offset * stride
    hist_last = tracks.row_start[track] + (start - tracks.first_step[track]) + cfg.history_steps - 1
    future_last = hist_last + cfg.future_steps
    internal = np.array([name.startswith(":") for name in tracks.lane_names], bool)
    edges = lane_edge_names(tracks.lane_names)
    edge_code = np.unique(np.array(edges, dtype=object), return_inverse=True)[1].astype(np.int64) \
        if edges else np.zeros(0, np.int64)
    internal_before = np.concatenate([[0], np.cumsum(internal[tracks.lane])])
    enters_junction = internal_before[future_last + 1] - internal_before[hist_last + 1] > 0
    crosses = enters_junction | (edge_code[tracks.lane[hist_last]]
                                 != edge_code[tracks.lane[future_last]])
    turn = classify_turns(tracks.heading_rad[future_last] - tracks.heading_rad[hist_last])
    rng = np.random.default_rng(cfg.seed)
    keep = crosses | (rng.random(len(track)) < cfg.non_junction_fraction)
    track, start, crosses, turn = track[keep], start[keep], crosses[keep], turn[keep]
    order = np.lexsort((track, start))
    return WindowPlan(track=track[order], start_step=start[order],
                      crosses_junction=crosses[order], turn=turn[order],
                      num_candidates=len(keep))


def cut_scenarios(tracks: Tracks, plan: WindowPlan, lanes: LaneGraph, cfg: SumoConfig,
                  source_file: str) -> Iterator[Scenario]:
    """Yield the planned windows as scenarios, in plan order.

    Args:
        tracks: All tracks of the simulation.
        plan: Windows to cut.
        lanes: The network's lanes.
        cfg: Window lengths and radii.
        source_file: Written to every scenario's ``source_file``.
    """
    window, hist = cfg.window_steps, cfg.history_steps
    steps = np.arange(window, dtype=np.int64)
    track_end = tracks.first_step + tracks.length  # one past the last step
    bounds = np.flatnonzero(np.diff(plan.start_step)) + 1
    for group in np.split(np.arange(plan.num_windows), bounds):
        if len(group) == 0:
            continue
        start = int(plan.start_step[group[0]])
        # Tracks observed at least once in the history [start, start + M).
        others = np.flatnonzero((tracks.first_step < start + hist) & (track_end > start))
        other_last = np.minimum(start + hist - 1, track_end[others] - 1)
        other_xy = tracks.xy_m[tracks.row_start[others] + other_last - tracks.first_step[others]]
        focal = plan.track[group]
        focal_rows = tracks.row_start[focal] + start + hist - 1 - tracks.first_step[focal]
        focal_xy = tracks.xy_m[focal_rows]
        near = np.hypot(focal_xy[:, None, 0] - other_xy[None, :, 0],
                        focal_xy[:, None, 1] - other_xy[None, :, 1]) <= cfg.agent_radius_m
        lane_sets = lanes.lanes_near(focal_xy, cfg.lane_radius_m)
        for j, index in enumerate(group.tolist()):
            f = int(focal[j])
            agents = np.concatenate([[f], others[near[j] & (others != f)]])
            local = start + steps[None, :] - tracks.first_step[agents][:, None]
            valid = (local >= 0) & (local < tracks.length[agents][:, None])
            rows = tracks.row_start[agents][:, None] + np.clip(
                local, 0, tracks.length[agents][:, None] - 1)
            xy = np.where(valid[..., None], tracks.xy_m[rows], 0.0)
            heading = np.where(valid, tracks.heading_rad[rows], 0.0).astype(np.float32)
            velocity = np.where(valid[..., None], tracks.velocity_mps[rows], 0.0).astype(
                np.float32)
            vehicle = tracks.vehicle_ids[f]
            yield Scenario(
                scenario_id=f"sumo-{cfg.seed}/{vehicle}/{start}",
                dataset="sumo",
                source_file=source_file,
                source_ids={
                    "seed": cfg.seed,
                    "network": cfg.network_label,
                    "vehicle": vehicle,
                    "track": tracks.track_ids[f],
                    "start_step": start,
                    "crosses_junction": bool(plan.crosses_junction[index]),
                    "turn": TURNS[int(plan.turn[index])],
                },
                sample_rate_hz=SAMPLE_RATE_HZ,
                history_steps=hist,
                future_steps=cfg.future_steps,
                track_ids=[tracks.track_ids[a] for a in agents.tolist()],
                object_types=[tracks.object_types[a] for a in agents.tolist()],
                xy_m=xy,
                heading_rad=heading,
                velocity_mps=velocity,
                valid=valid,
                focal_index=0,
                lanes=lanes.select(lane_sets[j]),
            )


# ----------------------------------------------------------------------------- adapter


class SumoAdapter(SourceAdapter):
    """Scenarios cut from one seeded SUMO simulation (no input files).

    Args:
        config: What to simulate and how to cut windows.
        workdir: Keep SUMO's files (network, routes, FCD, logs) here; default: a temporary
            directory removed once the FCD is read.
    """

    name = "sumo"

    def __init__(self, config: SumoConfig, workdir: Path | None = None) -> None:
        self.cfg = config
        self.workdir = workdir
        self.stats = SimulationStats()

    def input_files(self) -> list[Path]:
        """No input files: the simulator makes its data (a user's network is fingerprinted)."""
        return []

    def input_paths(self) -> dict[str, Path]:
        """A user's network file, where given."""
        return {"network file": Path(self.cfg.net_file)} if self.cfg.net_file else {}

    def config(self) -> dict[str, Any]:
        """The :class:`SumoConfig` as a dict."""
        return self.cfg.to_dict()

    def input_fingerprints(self) -> dict[str, str]:
        """The seed, the config hash, the SUMO version (and a user network's sha256)."""
        prints = {"seed": str(self.cfg.seed), "config": config_hash(self.cfg.to_dict()),
                  "sumo_version": sumo_version()}
        if self.cfg.net_file:
            prints["net_file"] = file_sha256(Path(self.cfg.net_file))
        return prints

    @property
    def source_file(self) -> str:
        """What every scenario names as its source (no temporary path, so bytes repeat)."""
        return f"sumo:{self.cfg.network_label}"

    def simulate(self, workdir: Path) -> tuple[Tracks, LaneGraph]:
        """Run SUMO in ``workdir`` and read its tracks and lanes (fills :attr:`stats`)."""
        cfg = self.cfg
        net_path = build_network(cfg.network, Path(cfg.net_file) if cfg.net_file else None,
                                 cfg.seed, workdir)
        network = SumoNetwork.from_net_file(net_path)
        period = cfg.demand_period_s or auto_demand_period(
            network.total_lane_length_m, network.diagonal_m, cfg.traffic_density_per_km)
        routes = route_demand(net_path, cfg.seed, cfg.duration_s, period, workdir)
        fcd_path, teleports, inserted, wall = run_sumo(net_path, routes, cfg.seed,
                                                       cfg.duration_s, cfg.lanechange_duration_s,
                                                       workdir)
        tracks = build_tracks(read_fcd(fcd_path), where=str(fcd_path))
        self.stats = SimulationStats(
            simulated_s=cfg.duration_s, demand_period_s=period, inserted=inserted,
            teleports=teleports, tracks=tracks.num_tracks,
            track_splits=tracks.num_tracks - len(set(tracks.vehicle_ids)), sumo_wall_s=wall)
        return tracks, network.lanes

    def scenarios(self) -> Iterator[Scenario]:
        """Simulate, then yield the planned windows in (start step, track) order.

        Raises:
            SimulationError: A SUMO tool failed or wrote no output.
            EmptyInputError: No vehicle was observed for a whole window.
        """
        if self.workdir is not None:
            self.workdir.mkdir(parents=True, exist_ok=True)
            tracks, lanes = self.simulate(self.workdir)
        else:
            with tempfile.TemporaryDirectory(prefix="teachers-sumo-") as tmp:
                tracks, lanes = self.simulate(Path(tmp))
        plan = plan_windows(tracks, self.cfg)
        self.stats.candidate_windows = plan.num_candidates
        if plan.num_windows == 0:
            raise EmptyInputError(f"{self.source_file}: seed {self.cfg.seed}, "
                                  f"{self.cfg.duration_s:g} s: no vehicle was observed for a "
                                  f"whole window of {self.cfg.window_steps} steps "
                                  f"({tracks.num_tracks} tracks); simulate longer")
        for scenario in cut_scenarios(tracks, plan, lanes, self.cfg, self.source_file):
            self.stats.windows += 1
            info = scenario.source_ids
            self.stats.junction_windows += int(info["crosses_junction"])
            self.stats.turns[info["turn"]] = self.stats.turns.get(info["turn"], 0) + 1
            yield scenario
