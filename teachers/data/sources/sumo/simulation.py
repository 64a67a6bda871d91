"""Running SUMO: network, random demand, simulation, and reading its floating-car data.

Every tool runs as a subprocess with all its outputs in one working directory:

1. the network: ``netgenerate`` (grid, spider, random) or a copy of a shipped/user ``.net.xml``;
2. random trips: ``randomTrips.py`` (run with this Python), seeded, departures binomial at the
   demand period;
3. routes: ``duarouter`` with the vehicle types of :data:`VEHICLE_TYPES` (IDM car following:
   Krauss jitters at a 0.1 s step), unroutable trips dropped;
4. the simulation: ``sumo`` at a 0.1 s step, smooth lane changes (``--lanechange.duration``),
   floating-car data written as Parquet by SUMO itself (this build has the Parquet feature;
   :func:`read_fcd` reads it with pyarrow).

A nonzero exit or a missing output raises :class:`~teachers.errors.SimulationError` naming the
command and the tail of its stderr.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from teachers.data.sources.sumo.network import (
    GENERATED_NETWORKS,
    netgenerate_command,
    osm_network_path,
    sumo_binary,
    sumo_home,
)
from teachers.errors import InputFormatError, InvalidValueError, MissingColumnError, SimulationError

#: Simulation step, seconds (10 Hz like the real datasets).
STEP_LENGTH_S = 0.1
#: A vehicle stuck this long is teleported by SUMO (its track is split there).
TIME_TO_TELEPORT_S = 120.0
#: Name of the vehicle-type distribution trips refer to.
TYPE_DISTRIBUTION = "mix"
#: FCD columns read, as SUMO names them in Parquet output.
FCD_COLUMNS: tuple[str, ...] = ("timestep_time", "vehicle_id", "vehicle_x", "vehicle_y",
                                "vehicle_angle", "vehicle_speed", "vehicle_type", "vehicle_lane")


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vehicle type of the demand.

    Attributes:
        type_id: SUMO vType id (appears in the FCD ``type`` column).
        vclass: SUMO vehicle class.
        object_type: Entry of :data:`teachers.data.formats.scenario.OBJECT_TYPES` it maps to.
        length_m: Bumper-to-bumper length (FCD positions are front bumpers).
        width_m: Width.
        max_speed_mps: Top speed.
        probability: Share of the demand.
    """

    type_id: str
    vclass: str
    object_type: str
    length_m: float
    width_m: float
    max_speed_mps: float
    probability: float


VEHICLE_TYPES: tuple[VehicleType, ...] = (
    VehicleType("car", "passenger", "vehicle", 4.5, 1.8, 50.0, 0.85),
    VehicleType("truck", "truck", "truck", 7.5, 2.4, 25.0, 0.10),
    VehicleType("bus", "bus", "bus", 12.0, 2.5, 22.0, 0.05),
)


def vehicle_types_xml(types: tuple[VehicleType, ...] = VEHICLE_TYPES) -> str:
    """The additional file declaring the vehicle types (IDM) as one distribution."""
    rows = "\n".join(
        f'    <vType id={quoteattr(t.type_id)} vClass="{t.vclass}" length="{t.length_m}" '
        f'width="{t.width_m}" maxSpeed="{t.max_speed_mps}" probability="{t.probability}" '
        'carFollowModel="IDM"/>'
        for t in types)
    return (f'<additional>\n  <vTypeDistribution id="{TYPE_DISTRIBUTION}">\n{rows}\n'
            "  </vTypeDistribution>\n</additional>\n")


# ----------------------------------------------------------------------------- subprocesses


def _tail(path: Path, chars: int = 2000) -> str:
    if not path.exists():
        return ""
    data = path.read_bytes()[-chars:]
    return data.decode(errors="replace").strip()


def run_tool(cmd: list[str], workdir: Path, name: str) -> str:
    """Run one tool in ``workdir``, stdout and stderr to ``<name>.out``/``<name>.err`` there.

    Args:
        cmd: Command line.
        workdir: Working directory (holds every output).
        name: Short name for the log files and messages.

    Returns:
        The tool's stdout.

    Raises:
        SimulationError: The tool could not start or exited nonzero.
    """
    out_path, err_path = workdir / f"{name}.out", workdir / f"{name}.err"
    env = {**os.environ, "SUMO_HOME": str(sumo_home())}
    try:
        with open(out_path, "wb") as out, open(err_path, "wb") as err:
            done = subprocess.run(cmd, cwd=workdir, stdout=out, stderr=err, env=env, check=False)
    except OSError as err:
        raise SimulationError(f"{name}: cannot run `{' '.join(cmd)}` ({err})") from err
    if done.returncode != 0:
        raise SimulationError(f"{name} exited with status {done.returncode}: `{' '.join(cmd)}`; "
                              f"stderr tail:\n{_tail(err_path)}")
    return out_path.read_text(errors="replace")


def require_output(path: Path, cmd: list[str], workdir: Path, name: str) -> Path:
    """Return ``path``, raising a :class:`SimulationError` when the tool did not write it."""
    if not path.is_file() or path.stat().st_size == 0:
        raise SimulationError(f"{name} wrote no {path.name} (expected in {workdir}): "
                              f"`{' '.join(cmd)}`; stderr tail:\n{_tail(workdir / f'{name}.err')}")
    return path


_TELEPORTS = re.compile(r"^\s*Teleports:\s*(\d+)", re.MULTILINE)
_INSERTED = re.compile(r"^\s*Inserted:\s*(\d+)", re.MULTILINE)


def parse_teleports(stdout: str) -> int:
    """The teleport count of sumo's end-of-run statistics (``--duration-log.statistics``).

    SUMO prints ``Teleports: N (Jam: ...)`` under ``Vehicles:`` only when N > 0.

    Raises:
        SimulationError: The statistics block is missing (``Inserted:`` not found).
    """
    found = _TELEPORTS.search(stdout)
    if found:
        return int(found.group(1))
    if _INSERTED.search(stdout) is None:
        raise SimulationError("sumo printed no vehicle statistics (expected 'Inserted: N' on "
                              f"stdout); stdout tail:\n{stdout[-1000:]}")
    return 0


def inserted_vehicles(stdout: str) -> int:
    """The ``Inserted:`` count of sumo's end-of-run statistics (0 when absent)."""
    found = _INSERTED.search(stdout)
    return int(found.group(1)) if found else 0


@dataclass(frozen=True)
class SimulationRun:
    """What one simulation left in its working directory.

    Attributes:
        net_path: The network simulated.
        fcd_path: Floating-car data (Parquet, written by SUMO).
        demand_period_s: Mean seconds between departures used.
        teleports: Teleports SUMO reported.
        inserted: Vehicles SUMO inserted.
        sumo_seconds: Wall time of the ``sumo`` run alone.
    """

    net_path: Path
    fcd_path: Path
    demand_period_s: float
    teleports: int
    inserted: int
    sumo_seconds: float


def build_network(network: str, net_file: Path | None, seed: int, workdir: Path) -> Path:
    """Produce the ``.net.xml`` to simulate in ``workdir``.

    Args:
        network: A generated network name or ``osm:<name>``; ignored when ``net_file`` is set.
        net_file: A user's own network.
        seed: netgenerate seed.
        workdir: Output directory.
    """
    if net_file is not None:
        if not net_file.is_file():
            raise InputFormatError(f"{net_file}: no such network file (expected a .net.xml)")
        suffix = ".net.xml.gz" if net_file.name.endswith(".gz") else ".net.xml"
        target = workdir / f"network{suffix}"
        shutil.copyfile(net_file, target)
        return target
    if network in GENERATED_NETWORKS:
        target = workdir / "network.net.xml"
        cmd = netgenerate_command(network, seed, target)
        run_tool(cmd, workdir, "netgenerate")
        return require_output(target, cmd, workdir, "netgenerate")
    source = osm_network_path(network.removeprefix("osm:"))
    target = workdir / f"network{''.join(source.suffixes[-3:])}"
    shutil.copyfile(source, target)
    return target


def route_demand(net_path: Path, seed: int, duration_s: float, period_s: float,
                 workdir: Path) -> Path:
    """Random trips (randomTrips.py) routed by duarouter; returns the route file.

    Args:
        net_path: Network.
        seed: Seed of both tools.
        duration_s: Departures in ``[0, duration_s)``.
        period_s: Mean seconds between departures.
        workdir: Output directory.
    """
    trips, routes = workdir / "trips.xml", workdir / "routes.rou.xml"
    types = workdir / "types.add.xml"
    types.write_text(vehicle_types_xml())
    random_trips = sumo_home() / "tools" / "randomTrips.py"
    cmd = [sys.executable, str(random_trips), "--net-file", str(net_path),
           "--output-trip-file", str(trips), "--seed", str(seed), "--begin", "0",
           "--end", f"{duration_s:g}", "--period", f"{period_s:.6g}", "--binomial", "4",
           "--fringe-factor", "5", "--random-departpos",
           "--trip-attributes", f'type="{TYPE_DISTRIBUTION}"']
    run_tool(cmd, workdir, "randomTrips")
    require_output(trips, cmd, workdir, "randomTrips")
    cmd = [str(sumo_binary("duarouter")), "--net-file", str(net_path), "--route-files", str(trips),
           "--additional-files", str(types), "--output-file", str(routes), "--seed", str(seed),
           "--ignore-errors", "--no-step-log", "--no-warnings"]
    run_tool(cmd, workdir, "duarouter")
    return require_output(routes, cmd, workdir, "duarouter")


def sumo_command(net_path: Path, routes: Path, fcd_path: Path | None, seed: int,
                 duration_s: float, lanechange_duration_s: float) -> list[str]:
    """The sumo command line (``fcd_path=None``: no FCD output, for benchmarks)."""
    cmd = [str(sumo_binary("sumo")), "--net-file", str(net_path), "--route-files", str(routes),
           "--begin", "0", "--end", f"{duration_s:g}", "--step-length", f"{STEP_LENGTH_S:g}",
           "--seed", str(seed), "--lanechange.duration", f"{lanechange_duration_s:g}",
           "--time-to-teleport", f"{TIME_TO_TELEPORT_S:g}", "--collision.action", "warn",
           "--no-step-log", "--duration-log.statistics"]
    if fcd_path is not None:
        cmd += ["--fcd-output", str(fcd_path), "--output.format", "parquet",
                "--fcd-output.attributes", "x,y,angle,speed,type,lane",
                "--fcd-output.skip-empty"]
    return cmd


def run_sumo(net_path: Path, routes: Path, seed: int, duration_s: float,
             lanechange_duration_s: float, workdir: Path,
             write_fcd: bool = True) -> tuple[Path, int, int, float]:
    """Run the simulation; returns (fcd path, teleports, inserted, wall seconds)."""
    import time

    fcd = workdir / "fcd.parquet"
    cmd = sumo_command(net_path, routes, fcd if write_fcd else None, seed, duration_s,
                       lanechange_duration_s)
    start = time.perf_counter()
    stdout = run_tool(cmd, workdir, "sumo")
    seconds = time.perf_counter() - start
    if write_fcd:
        require_output(fcd, cmd, workdir, "sumo")
    return fcd, parse_teleports(stdout), inserted_vehicles(stdout), seconds


# ----------------------------------------------------------------------------- FCD


@dataclass(frozen=True, eq=False)
class FcdTable:
    """Floating-car data, ``R`` rows (one per vehicle and step), as SUMO reports them.

    Attributes:
        step: ``[R]`` int64 step index (time / 0.1 s).
        vehicle: ``[R]`` int64 index into ``vehicle_names``.
        front_xy_m: ``[R, 2]`` float64 front-bumper position.
        angle_deg: ``[R]`` float64, degrees clockwise from north (SUMO convention).
        speed_mps: ``[R]`` float64.
        type_index: ``[R]`` int64 index into ``type_names``.
        lane: ``[R]`` int64 index into ``lane_names``.
        vehicle_names: SUMO vehicle ids.
        type_names: SUMO vType ids.
        lane_names: SUMO lane ids.
    """

    step: np.ndarray
    vehicle: np.ndarray
    front_xy_m: np.ndarray
    angle_deg: np.ndarray
    speed_mps: np.ndarray
    type_index: np.ndarray
    lane: np.ndarray
    vehicle_names: list[str]
    type_names: list[str]
    lane_names: list[str]

    @property
    def num_rows(self) -> int:
        """Number of rows R."""
        return int(self.step.shape[0])


def _codes(column: pa.ChunkedArray) -> tuple[np.ndarray, list[str]]:
    encoded = column.combine_chunks().dictionary_encode()
    return (np.asarray(encoded.indices.to_numpy(zero_copy_only=False), np.int64),
            [str(v) for v in encoded.dictionary.to_pylist()])


def fcd_from_table(table: pa.Table, where: str) -> FcdTable:
    """Check and decode a SUMO FCD table (columns :data:`FCD_COLUMNS`).

    Args:
        table: FCD as SUMO writes it in Parquet.
        where: The file, for messages.

    Raises:
        MissingColumnError: A column of :data:`FCD_COLUMNS` is absent.
        InvalidValueError: A time, position, angle or speed is NaN/inf or null, an id is null,
            or a time is not a multiple of the step length. Rows of time steps without
            vehicles (every vehicle column null) are dropped.
    """
    missing = [name for name in FCD_COLUMNS if name not in table.column_names]
    if missing:
        raise MissingColumnError(f"{where}: FCD lacks columns {missing}; expected all of "
                                 f"{list(FCD_COLUMNS)} (found {table.column_names})")
    # A time step without vehicles is one row whose vehicle columns are all null.
    vehicle_columns = [name for name in FCD_COLUMNS if name != "timestep_time"]
    empty_step = pc.is_null(table.column(vehicle_columns[0]))
    for name in vehicle_columns[1:]:
        empty_step = pc.and_kleene(empty_step, pc.is_null(table.column(name)))
    if pc.any(empty_step).as_py():
        table = table.filter(pc.invert(empty_step))
    numeric = {}
    for name in ("timestep_time", "vehicle_x", "vehicle_y", "vehicle_angle", "vehicle_speed"):
        column = table.column(name)
        if column.null_count:
            raise InvalidValueError(f"{where}: FCD column {name} has {column.null_count} nulls, "
                                    "expected a number in every row")
        values = np.asarray(column.to_numpy(), np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            raise InvalidValueError(f"{where}: FCD column {name} has {int(bad.sum())} NaN/inf "
                                    f"values (first at row {int(np.argmax(bad))}), expected "
                                    "finite numbers")
        numeric[name] = values
    for name in ("vehicle_id", "vehicle_type", "vehicle_lane"):
        if table.column(name).null_count:
            raise InvalidValueError(f"{where}: FCD column {name} has "
                                    f"{table.column(name).null_count} nulls, expected an id "
                                    "in every row")
    steps_f = numeric["timestep_time"] / STEP_LENGTH_S
    step = np.rint(steps_f).astype(np.int64)
    if np.any(np.abs(steps_f - step) > 1e-3):
        raise InvalidValueError(f"{where}: FCD times are not multiples of the {STEP_LENGTH_S} s "
                                "step length")
    vehicle, vehicle_names = _codes(table.column("vehicle_id"))
    type_index, type_names = _codes(table.column("vehicle_type"))
    lane, lane_names = _codes(table.column("vehicle_lane"))
    return FcdTable(
        step=step,
        vehicle=vehicle,
        front_xy_m=np.stack([numeric["vehicle_x"], numeric["vehicle_y"]], axis=1),
        angle_deg=numeric["vehicle_angle"],
        speed_mps=numeric["vehicle_speed"],
        type_index=type_index,
        lane=lane,
        vehicle_names=vehicle_names,
        type_names=type_names,
        lane_names=lane_names,
    )


def read_fcd(path: Path) -> FcdTable:
    """Read SUMO's Parquet FCD output (see :func:`fcd_from_table`).

    Raises:
        InputFormatError: Not a readable Parquet file.
    """
    try:
        table = pq.read_table(path, columns=[c for c in FCD_COLUMNS
                                             if c in pq.read_schema(path).names])
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: FCD is not a readable Parquet file ({err})") from err
    return fcd_from_table(table, str(path))
