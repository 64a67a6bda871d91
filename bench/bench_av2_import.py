"""Benchmark the Argoverse 2 import against raw reads of the same files, in one run.

Makes ``--scenarios`` AV2-format scenarios by copying the real sample with a new scenario id and
jittered positions (the map archive is copied byte for byte), then times, alternately,

* baseline (the floor): ``pyarrow.parquet.read_table`` + ``json.load`` of every file, nothing
  else;
* import: ``teachers.data.sources.base.convert`` with :class:`Argoverse2Adapter` (discover, hash the
  inputs, parse, validate, crop lanes, encode, write zstd shards and the manifest), the same
  work as ``teachers data import av2``, in one process (the AV2 import has no ``--workers``).

Arrow is pinned to one thread so that "per core" means one core; of ``--repeats`` runs each
keeps the one with the least CPU time, and the table gives wall-clock and CPU-time rates with
the 1-minute load average (``os.getloadavg``) at the end of that run. On a busy machine the
absolute rates fall with the load; the ratio to the baseline timed beside it is what compares
across runs. Target: >= 200 scenarios/s per core of CPU time for the import.

Usage::

    .venv/bin/python bench/bench_av2_import.py --scenarios 300
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable
from functools import partial
from pathlib import Path

os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config  # noqa: E402
from teachers.data.sources.base import convert  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "av2-sample"
TARGET_PER_CORE = 200.0
BASELINE = "baseline: read_table + json.load"
IMPORT = "teachers data import av2"


def make_scenarios(sample_dir: Path, out_dir: Path, count: int, seed: int) -> list[Path]:
    """Write ``count`` perturbed copies of the sample; return their parquet paths."""
    (parquet,) = sorted(sample_dir.rglob("scenario_*.parquet"))
    (map_path,) = sorted(parquet.parent.glob("log_map_archive_*.json"))
    table = pq.read_table(parquet)
    rng = np.random.default_rng(seed)
    x = table["position_x"].to_numpy()
    y = table["position_y"].to_numpy()
    names = table.schema.names
    paths = []
    for _ in range(count):
        sid = str(uuid.UUID(bytes=rng.bytes(16), version=4))
        folder = out_dir / sid
        folder.mkdir(parents=True)
        variant = table.set_column(names.index("scenario_id"), "scenario_id",
                                   pa.array([sid] * table.num_rows, pa.string()))
        for name, base in (("position_x", x), ("position_y", y)):
            jitter = rng.normal(0.0, 0.05, len(base))
            variant = variant.set_column(names.index(name), name, pa.array(base + jitter))
        path = folder / f"scenario_{sid}.parquet"
        pq.write_table(variant, path)
        shutil.copyfile(map_path, folder / f"log_map_archive_{sid}.json")
        paths.append(path)
    return paths


def timed(run: Callable[[], object]) -> tuple[float, float]:
    """Wall and CPU seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    run()
    return time.perf_counter() - wall, time.process_time() - cpu


def baseline(paths: list[Path]) -> None:
    """Raw reads only: what any importer must pay."""
    for parquet in paths:
        pq.read_table(parquet)
        sid = parquet.name.removeprefix("scenario_").removesuffix(".parquet")
        with open(parquet.with_name(f"log_map_archive_{sid}.json")) as handle:
            json.load(handle)


def import_av2(root: Path, out: Path) -> None:
    """What ``teachers data import av2 ROOT --out OUT`` runs."""
    convert(Argoverse2Adapter(Argoverse2Config(root=root)), out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=1000)
    parser.add_argument("--sample", type=Path, default=SAMPLE)
    parser.add_argument("--repeats", type=int, default=3,
                        help="keep the run with the least CPU time of this many")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)

    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_av2_") as tmp:
        root = Path(tmp) / "in"
        start = time.perf_counter()
        paths = make_scenarios(args.sample.resolve(), root, args.scenarios, args.seed)
        print(f"made {len(paths)} scenarios in {time.perf_counter() - start:.1f} s under {root}")

        # stage -> (wall s, cpu s, 1-minute load average at its end) of its least-CPU run
        results: dict[str, tuple[float, float, float]] = {}
        for repeat in range(args.repeats):
            runs: dict[str, Callable[[], object]] = {
                BASELINE: partial(baseline, paths),
                IMPORT: partial(import_av2, root, Path(tmp) / f"out{repeat}"),
            }
            for name, run in runs.items():
                wall, cpu = timed(run)
                best = results.get(name)
                if best is None or cpu < best[1]:
                    results[name] = (wall, cpu, os.getloadavg()[0])
    load_end = os.getloadavg()

    n = len(paths)
    print(f"\n{'stage':36} {'scenarios':>9} {'wall s':>8} {'cpu s':>8} {'scen/s':>8} "
          f"{'scen/s/core':>12} {'load 1m':>8}")
    for name, (wall, cpu, load) in results.items():
        print(f"{name:36} {n:9d} {wall:8.2f} {cpu:8.2f} {n / wall:8.0f} {n / cpu:12.0f} "
              f"{load:8.2f}")
    base_cpu, ours_cpu = results[BASELINE][1], results[IMPORT][1]
    per_core = n / ours_cpu
    print(f"\nimport costs {ours_cpu / base_cpu:.2f}x the raw reads' CPU time "
          f"({1e3 * (ours_cpu - base_cpu) / n:+.2f} ms/scenario of our own work); raw reads "
          f"{n / base_cpu:.0f} scenarios/s per core, import {per_core:.0f} vs target "
          f"{TARGET_PER_CORE:.0f}: {'met' if per_core >= TARGET_PER_CORE else 'NOT met'}")
    print("load average (1, 5, 15 min): "
          f"{' '.join(f'{v:.2f}' for v in load_start)} at the start, "
          f"{' '.join(f'{v:.2f}' for v in load_end)} at the end, on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
