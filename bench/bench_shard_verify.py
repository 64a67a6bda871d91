"""Cost of checking shards against their manifest on read: verified reads against plain ones.

Two shard sets of about ``--mb`` MB each are written to a temporary directory through the
package's writers (so their manifests record every shard's size and sha256):

* ``scenarios``: straight-road scenarios (:func:`~teachers.data.sources.synthetic.
  straight_road_scenario`, 8 agents x 110 steps), zstd, as ``write_scenario_shards`` writes
  them; distinct scenario ids in every shard, the rows otherwise repeat;
* ``predictions``: one member's random-walk trajectories (K=6, T=60), byte-stream-split + lz4,
  as ``write_prediction_shard`` writes them.

Each set is then read, in the same process, interleaved ``--repeat`` times, by

* ``plain read_table``: ``pq.read_table(path)`` per shard, what every reader did before
  (the baseline, ratio 1.00);
* ``verified read_shard_table``: :func:`read_shard_table`, which reads each file's bytes once,
  parses the table from them while a second thread hashes them, and checks size and sha256
  against the manifest;
* ``sha256 pass + read_table``: a separate hashing pass before the plain read, what checking
  costs when the file is read twice;
* the whole reader (``iter_scenarios`` / ``read_prediction_shard`` over ``shard_paths``) with
  verification off (the manifest lookup patched out, so it reads as before) and on.

The files sit in the page cache after the first repeat, so the ratios are CPU cost (hashing,
the copy into one buffer), the worst case for verification: from a cold disk or a network
file system the read dominates and the plain and verified reads move the same bytes once. The
hash runs beside the parse, so on a loaded machine (few free cores) it costs more than on an
idle one.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_shard_verify.py [--mb 200] [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import gc
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import teachers.data.formats.shards as shards_module
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import read_prediction_shard, write_prediction_shard
from teachers.data.formats.scenario_arrow import scenarios_to_table
from teachers.data.formats.shards import (
    SHARD_PATTERN,
    ShardSetSpec,
    ShardSetWriter,
    atomic_write_parquet,
    file_sha256,
    iter_scenarios,
    read_shard_table,
    shard_paths,
)
from teachers.data.sources.synthetic import straight_road_scenario

PRED_STEPS = 60
PRED_MODES = 6


def write_scenario_set(out: Path, target_mb: float, per_shard: int) -> None:
    """About ``target_mb`` MB of scenario shards of ``per_shard`` scenarios each."""
    base = scenarios_to_table([
        straight_road_scenario(f"bench/{i}", num_agents=8, num_steps=110, history_steps=50,
                               future_steps=60, seed=i) for i in range(per_shard)])
    writer = ShardSetWriter(out, ShardSetSpec("scenarios", {"bench": "verify"}, {}, per_shard))
    writer.prepare()
    entries, written, index = [], 0, 0
    while written < target_mb * 1e6:
        ids = pa.array([f"bench/{index}/{i}" for i in range(per_shard)], pa.string())
        table = base.set_column(base.schema.get_field_index("scenario_id"),
                                base.schema.field("scenario_id"), ids)
        name = SHARD_PATTERN.format(index)
        atomic_write_parquet(writer.path(name), table, use_dictionary=["dataset", "source_file"])
        entries.append({"name": name, "num_rows": per_shard})
        written += writer.path(name).stat().st_size
        index += 1
    writer.finish(entries)


def write_prediction_set(out: Path, target_mb: float, per_shard: int) -> None:
    """About ``target_mb`` MB of one member's prediction shards."""
    writer = ShardSetWriter(out, ShardSetSpec("predictions", {"member_id": "m0"}, {},
                                              per_shard))
    writer.prepare()
    rng = np.random.default_rng(0)
    entries, written, index = [], 0, 0
    while written < target_mb * 1e6:
        step_m = rng.uniform(0.0, 2.0, (per_shard, PRED_MODES, PRED_STEPS, 2))
        logits = rng.normal(0.0, 1.5, (per_shard, PRED_MODES))
        probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        pred = Predictions("m0", [f"bench/{index}/{i}" for i in range(per_shard)],
                           np.cumsum(step_m, axis=2).astype(np.float32),
                           probs.astype(np.float32), rng.uniform(-5e3, 5e3, (per_shard, 2)),
                           rng.uniform(-np.pi, np.pi, per_shard))
        name = SHARD_PATTERN.format(index)
        write_prediction_shard(writer.path(name), pred)
        entries.append({"name": name, "num_rows": per_shard * PRED_MODES})
        written += writer.path(name).stat().st_size
        index += 1
    writer.finish(entries, num_modes=PRED_MODES, future_steps=PRED_STEPS)


@contextmanager
def verification_off() -> Iterator[None]:
    """Readers as before verification: no manifest record is found for any shard."""
    saved = shards_module.shard_record
    shards_module.shard_record = lambda path: None
    try:
        yield
    finally:
        shards_module.shard_record = saved


def unverified(read: Callable[[], object]) -> Callable[[], object]:
    """``read`` with verification off."""
    def run() -> object:
        with verification_off():
            return read()
    return run


def time_round_robin(operations: dict[str, Callable[[], object]],
                     repeat: int) -> dict[str, tuple[float, float]]:
    """(best, median) wall seconds per operation, the operations interleaved ``repeat`` times.

    Interleaving keeps a load change on a shared machine from favouring one operation, and
    rotating the order keeps the one after a memory-hungry operation from always paying.
    """
    times: dict[str, list[float]] = {name: [] for name in operations}
    names = list(operations)
    for round_ in range(repeat):
        # Each round starts at another operation, so none always runs first (or after one).
        shift = round_ % len(names)
        for name in names[shift:] + names[:shift]:
            fn = operations[name]
            gc.collect()
            started = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - started)
    return {name: (min(t), statistics.median(t)) for name, t in times.items()}


def operations(kind: str, root: Path) -> dict[str, Callable[[], object]]:
    """The reads of one set; the first is the baseline."""
    paths = shard_paths(root)

    def plain() -> object:
        return [pq.read_table(p) for p in paths]

    def verified() -> object:
        return [read_shard_table(p) for p in paths]

    def hash_then_read() -> object:
        return [(file_sha256(p), pq.read_table(p)) for p in paths]

    if kind == "scenarios":
        def reader() -> object:
            return sum(1 for _ in iter_scenarios(root))
        name = "iter_scenarios"
    else:
        def reader() -> object:
            return [read_prediction_shard(p, PRED_STEPS) for p in shard_paths(root)]
        name = "read_prediction_shard"
    return {"plain read_table (baseline)": plain,
            "verified read_shard_table": verified,
            "sha256 pass + read_table": hash_then_read,
            f"{name}, verification off (baseline)": unverified(reader),
            f"{name}, verified": reader}


def main() -> None:
    """Build the sets, time the reads, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mb", type=float, default=200.0, help="MB on disk per set.")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--kinds", default="scenarios,predictions")
    parser.add_argument("--dir", type=Path, default=None,
                        help="Where to write (default: a temporary directory).")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-verify-", dir=args.dir))
    try:
        results: dict[str, dict[str, tuple[float, float]]] = {}
        sizes: dict[str, tuple[int, int]] = {}
        for kind in args.kinds.split(","):
            root = work / kind
            started = time.perf_counter()
            if kind == "scenarios":
                write_scenario_set(root, args.mb, per_shard=1000)
            else:
                write_prediction_set(root, args.mb, per_shard=8192)
            paths = shard_paths(root)
            sizes[kind] = (len(paths), sum(p.stat().st_size for p in paths))
            print(f"{kind}: wrote {sizes[kind][0]} shards, {sizes[kind][1] / 1e6:.0f} MB in "
                  f"{time.perf_counter() - started:.0f} s", flush=True)
            ops = operations(kind, root)
            for fn in ops.values():  # warm the page cache and the imports
                fn()
            results[kind] = time_round_robin(ops, args.repeat)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print(f"\nbest and median of {args.repeat} interleaved repeats, files in the page cache; "
          f"load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    header = (f"{'set':12s} {'read':52s} {'best s':>7s} {'median s':>8s} {'MB/s':>6s} "
              f"{'x best':>7s} {'x median':>8s}")
    print(header)
    print("-" * len(header))
    for kind, timings in results.items():
        names = list(timings)
        mb = sizes[kind][1] / 1e6
        for i, name in enumerate(names):
            best, median = timings[name]
            # Table reads against the plain read; the whole reader against itself unverified.
            base_best, base_median = timings[names[3] if i >= 3 else names[0]]
            print(f"{kind:12s} {name:52s} {best:7.2f} {median:8.2f} {mb / best:6.0f} "
                  f"{best / base_best:7.2f} {median / base_median:8.2f}")
    print("x: time over the baseline of the row's group (plain read_table for the table "
          "reads, the same reader with verification off for the whole reader)")


if __name__ == "__main__":
    main()
