"""Benchmark the Argoverse 2 import against raw reads of the same files, in one run.

Makes ``--scenarios`` AV2-format scenarios by copying the real sample with a new scenario id and
jittered positions (the map archive is copied byte for byte), then times

* baseline: ``pyarrow.parquet.read_table`` + ``json.load`` of every file, nothing else;
* import: ``teachers.data.sources.base.convert`` with :class:`Argoverse2Adapter` (discover, hash the
  inputs, parse, validate, crop lanes, encode, write zstd shards and the manifest).

Arrow is pinned to one thread so that "per core" means one core; the table reports both
wall-clock and CPU-time rates. Target: >= 200 scenarios/s per core for the import.

Usage::

    .venv/bin/python bench/bench_av2_import.py --scenarios 1000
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
from pathlib import Path

os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config  # noqa: E402
from teachers.data.sources.base import convert  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "av2-sample"
TARGET_PER_CORE = 200.0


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

    with tempfile.TemporaryDirectory(prefix="bench_av2_") as tmp:
        root = Path(tmp) / "in"
        start = time.perf_counter()
        paths = make_scenarios(args.sample.resolve(), root, args.scenarios, args.seed)
        print(f"made {len(paths)} scenarios in {time.perf_counter() - start:.1f} s under {root}")

        results: dict[str, tuple[float, float]] = {}
        for repeat in range(args.repeats):
            runs: dict[str, Callable[[], object]] = {
                "baseline: read_table + json.load": lambda: baseline(paths),
                "teachers data import av2": lambda r=repeat: convert(
                    Argoverse2Adapter(Argoverse2Config(root=root)), Path(tmp) / f"out{r}"),
            }
            for name, run in runs.items():
                wall, cpu = timed(run)
                best = results.get(name)
                results[name] = (wall, cpu) if best is None or cpu < best[1] else best

    n = len(paths)
    print(f"\n{'stage':36} {'scenarios':>9} {'wall s':>8} {'cpu s':>8} {'scen/s':>8} "
          f"{'scen/s/core':>12}")
    for name, (wall, cpu) in results.items():
        print(f"{name:36} {n:9d} {wall:8.2f} {cpu:8.2f} {n / wall:8.0f} {n / cpu:12.0f}")
    base_cpu = results["baseline: read_table + json.load"][1]
    ours_cpu = results["teachers data import av2"][1]
    per_core = n / ours_cpu
    print(f"\nimport costs {ours_cpu / base_cpu:.2f}x the raw reads "
          f"({1e3 * (ours_cpu - base_cpu) / n:.2f} ms/scenario of our own work); "
          f"{per_core:.0f} scenarios/s per core vs target {TARGET_PER_CORE:.0f}: "
          f"{'met' if per_core >= TARGET_PER_CORE else 'NOT met'}")


if __name__ == "__main__":
    main()
