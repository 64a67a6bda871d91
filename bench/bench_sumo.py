"""Benchmark: SUMO scenario generation (simulation + cutting + writing) in windows per second.

Runs in one process, on the same seed and network:

* baseline ``sumo alone``: netgenerate + randomTrips + duarouter + sumo without FCD output;
* ``sumo + parquet FCD``: the same with SUMO writing floating-car data;
* ``teachers data simulate``: the whole adapter (the above, reading FCD, splitting tracks,
  cutting windows, cropping lanes, writing shards).

The difference between the last and the first rows is our post-processing overhead. Exits 1
when the full pipeline makes fewer than ``--min-rate`` windows per wall-clock second.

Usage::

    .venv/bin/python bench/bench_sumo.py [--duration 300] [--network grid] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from teachers.data.sources.base import convert  # noqa: E402
from teachers.data.sources.sumo.adapter import SumoAdapter, SumoConfig, auto_demand_period  # noqa: E402
from teachers.data.sources.sumo.network import SumoNetwork, sumo_version  # noqa: E402
from teachers.data.sources.sumo.simulation import build_network, route_demand, run_sumo  # noqa: E402


def sumo_only(cfg: SumoConfig, write_fcd: bool) -> tuple[float, int]:
    """Wall seconds and teleports of network + demand + sumo, without our post-processing."""
    with tempfile.TemporaryDirectory(prefix="bench-sumo-") as tmp:
        workdir = Path(tmp)
        start = time.perf_counter()
        net = build_network(cfg.network, None, cfg.seed, workdir)
        lanes = SumoNetwork.from_net_file(net)  # the adapter needs it for the demand size too
        period = cfg.demand_period_s or auto_demand_period(
            lanes.total_lane_length_m, lanes.diagonal_m, cfg.traffic_density_per_km)
        routes = route_demand(net, cfg.seed, cfg.duration_s, period, workdir)
        _, teleports, _, _ = run_sumo(net, routes, cfg.seed, cfg.duration_s,
                                      cfg.lanechange_duration_s, workdir, write_fcd=write_fcd)
        return time.perf_counter() - start, teleports


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0, help="simulated seconds")
    parser.add_argument("--network", default="grid")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--min-rate", type=float, default=300.0,
                        help="required windows per second of the full pipeline")
    args = parser.parse_args()
    cfg = SumoConfig(seed=args.seed, duration_s=args.duration, network=args.network)

    base_s, base_tp = sumo_only(cfg, write_fcd=False)
    fcd_s, fcd_tp = sumo_only(cfg, write_fcd=True)
    with tempfile.TemporaryDirectory(prefix="bench-shards-") as tmp:
        adapter = SumoAdapter(cfg)
        start = time.perf_counter()
        manifest = convert(adapter, Path(tmp) / "shards", overwrite=True)
        full_s = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in (Path(tmp) / "shards").iterdir()) / 1e6
    stats = adapter.stats
    windows = int(manifest["num_rows"])
    rate = windows / full_s

    table = Table(title=f"SUMO generation: {cfg.network}, seed {cfg.seed}, "
                        f"{cfg.duration_s:g} s simulated ({sumo_version()})")
    for column in ("run", "sim s", "wall s", "windows", "windows/s", "windows/sim min",
                   "teleports", "junction frac"):
        table.add_column(column, justify="left" if column == "run" else "right")
    table.add_row("baseline: sumo alone (no FCD)", f"{cfg.duration_s:g}", f"{base_s:.2f}",
                  "-", "-", "-", str(base_tp), "-")
    table.add_row("sumo + parquet FCD", f"{cfg.duration_s:g}", f"{fcd_s:.2f}", "-", "-", "-",
                  str(fcd_tp), "-")
    table.add_row("teachers data simulate", f"{cfg.duration_s:g}", f"{full_s:.2f}",
                  str(windows), f"{rate:.0f}", f"{windows / (cfg.duration_s / 60):.0f}",
                  str(stats.teleports), f"{stats.junction_fraction:.2f}")
    console = Console(width=150)
    console.print(table)
    console.print(f"vehicles {stats.inserted}, tracks {stats.tracks} ({stats.track_splits} "
                  f"splits), demand period {stats.demand_period_s:.2f} s, candidate windows "
                  f"{stats.candidate_windows}, turns {dict(sorted(stats.turns.items()))}, "
                  f"shards {size_mb:.0f} MB")
    console.print(f"our overhead over sumo alone: {full_s - base_s:.2f} s "
                  f"({(full_s - base_s) / max(windows, 1) * 1e3:.2f} ms per window); "
                  f"over sumo + FCD: {full_s - fcd_s:.2f} s")
    ok = rate >= args.min_rate
    console.print(f"{'PASS' if ok else 'FAIL'}: {rate:.0f} windows/s vs required "
                  f"{args.min_rate:.0f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
