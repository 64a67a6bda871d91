"""Prediction-shard write/read throughput: our writer and reader against raw pyarrow, one run.

One member's predictions of realistic size (default 20,000 scenarios x 6 modes x 30 steps:
120,000 rows, ~33 MB in memory) are written and read back by

* ``ours``: :func:`write_prediction_shard` (numpy -> table, byte-stream-split + lz4 floats,
  dictionary ids, fsync, atomic rename) and :func:`read_prediction_shard` (read, schema and
  content validation, numpy arrays out);
* ``pyarrow default``: ``pq.write_table`` / ``pq.read_table`` of the same, prebuilt table with
  default settings (snappy, dictionary on);
* ``plain zstd``: ``pq.write_table(..., compression="zstd")`` with the same dictionary columns
  as ours but no byte-stream-split, to show what byte-stream-split buys on disk.

Throughput is logical bytes (the in-memory Arrow table) and rows per second, best of
``--repeat`` runs. Target: ours >= 80 % of the raw pyarrow throughput.

Run: ``.venv/bin/python bench/bench_prediction_shards.py [--scenarios 20000] [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import (
    FLOAT_COLUMNS,
    predictions_to_table,
    read_prediction_shard,
    write_prediction_shard,
)


def synthetic_predictions(num_scenarios: int, num_modes: int, future_steps: int,
                          seed: int = 0) -> Predictions:
    """Smooth, plausible trajectories (integrated noisy velocities) and softmax scores."""
    rng = np.random.default_rng(seed)
    speed_mps = rng.uniform(0.0, 20.0, (num_scenarios, num_modes, 1))
    yaw_rate = rng.normal(0.0, 0.05, (num_scenarios, num_modes, 1))
    steps = np.arange(1, future_steps + 1)
    heading = yaw_rate * steps
    step_m = speed_mps * 0.1 * (1 + rng.normal(0.0, 0.02, (num_scenarios, num_modes,
                                                           future_steps)))
    pred_xy_m = np.stack([np.cumsum(step_m * np.cos(heading), axis=-1),
                          np.cumsum(step_m * np.sin(heading), axis=-1)], axis=-1)
    logits = rng.normal(0.0, 1.5, (num_scenarios, num_modes))
    probs = np.exp(logits - logits.max(axis=1, keepdims=True))
    probs /= probs.sum(axis=1, keepdims=True)
    return Predictions(
        "m00-seed0-lr1e-03",
        [f"{rng.integers(0, 2**63):016x}-{i:06d}" for i in range(num_scenarios)],
        pred_xy_m.astype(np.float32), probs.astype(np.float32),
        rng.uniform(-5000.0, 5000.0, (num_scenarios, 2)),
        rng.uniform(-np.pi, np.pi, num_scenarios))


def time_round_robin(operations: dict[str, Callable[[], object]],
                     repeat: int) -> dict[str, tuple[float, float]]:
    """(best, median) wall seconds per operation, the operations interleaved ``repeat`` times.

    Interleaving keeps a load change on a shared machine from favouring one operation.
    """
    times: dict[str, list[float]] = {name: [] for name in operations}
    for _ in range(repeat):
        for name, fn in operations.items():
            started = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - started)
    return {name: (min(t), statistics.median(t)) for name, t in times.items()}


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", type=int, default=20_000)
    parser.add_argument("--modes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--dir", type=Path, default=None,
                        help="Where to write (default: a temporary directory).")
    args = parser.parse_args()

    pred = synthetic_predictions(args.scenarios, args.modes, args.steps)
    table = predictions_to_table(pred)
    logical_mb = table.nbytes / 1e6
    rows = table.num_rows
    work = Path(tempfile.mkdtemp(prefix="bench-pred-", dir=args.dir))
    ours, raw, zstd = work / "ours.parquet", work / "raw.parquet", work / "zstd.parquet"
    bss, bsz = work / "bss.parquet", work / "bsz.parquet"
    try:
        dictionary = ["scenario_id", "member_id"]
        writes = time_round_robin({
            "ours write (numpy -> file)": lambda: write_prediction_shard(ours, pred),
            "pyarrow default write": lambda: pq.write_table(table, raw),
            "plain zstd write": lambda: pq.write_table(table, zstd, compression="zstd",
                                                       use_dictionary=dictionary),
            "  of which numpy -> table": lambda: predictions_to_table(pred),
            "  of which table -> file (bss+lz4)": lambda: pq.write_table(
                table, bss, compression="lz4", use_dictionary=dictionary,
                use_byte_stream_split=FLOAT_COLUMNS),
            "bss+zstd write (alternative)": lambda: pq.write_table(
                table, bsz, compression="zstd", use_dictionary=dictionary,
                use_byte_stream_split=FLOAT_COLUMNS),
        }, args.repeat)
        reads = time_round_robin({
            "ours read (file -> validated numpy)": lambda: read_prediction_shard(ours,
                                                                                 args.steps),
            "pyarrow default read": lambda: pq.read_table(raw),
            "plain zstd read": lambda: pq.read_table(zstd),
            "bss+zstd read (alternative)": lambda: pq.read_table(bsz),
            "  of which read_table (no validation)": lambda: pq.read_table(ours),
        }, args.repeat)
        results = {**writes, **reads}
        sizes = {"ours": ours.stat().st_size, "pyarrow": raw.stat().st_size,
                 "plain zstd": zstd.stat().st_size, "bss+zstd": bsz.stat().st_size}
        got = read_prediction_shard(ours, args.steps)
        assert np.array_equal(got.pred_xy_m, pred.pred_xy_m)
        assert got.scenario_ids == pred.scenario_ids
    finally:
        shutil.rmtree(work, ignore_errors=True)

    load = os.getloadavg()[0]
    print(f"{args.scenarios} scenarios x {args.modes} modes x {args.steps} steps: {rows} rows, "
          f"{logical_mb:.1f} MB in memory; best of {args.repeat}; load {load:.2f} on "
          f"{os.cpu_count()} cores")
    header = f"{'operation':38s} {'best ms':>8s} {'median ms':>9s} {'MB/s':>7s} " \
             f"{'Mrows/s':>8s} {'vs pyarrow':>10s}"
    print(header)
    print("-" * len(header))
    for name, (best, median) in results.items():
        base = results["pyarrow default write" if name in writes else "pyarrow default read"][0]
        ratio = "-" if name.startswith(" ") else f"{base / best:.0%}"
        print(f"{name:38s} {best * 1e3:8.1f} {median * 1e3:9.1f} {logical_mb / best:7.0f} "
              f"{rows / best / 1e6:8.2f} {ratio:>10s}")
    print()
    print(f"{'file':12s} {'MB on disk':>10s} {'vs pyarrow':>10s}")
    for name, size in sizes.items():
        print(f"{name:12s} {size / 1e6:10.2f} {size / sizes['pyarrow']:10.0%}")


if __name__ == "__main__":
    main()
