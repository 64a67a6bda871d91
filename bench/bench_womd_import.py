"""Benchmark the WOMD import's wire decoder against protobuf's pure-Python parser, in one run.

Makes ``--records`` copies of the real sample record (``../shared/data/womd-sample``), each under
its own scenario id, in two TFRecord files, then times

* ``protobuf parse``: ``Scenario.FromString`` of every record (protobuf 3.20.2's pure-Python
  parser, which commonroad-io pins): what the import paid per record before the wire decoder;
* ``protobuf decoder``: that parse plus copying the fields into a ``WomdRecord``
  (``--decoder protobuf``);
* ``wire decode``: :func:`teachers.data.sources.womd.wire.decode_scenario` of every record;
* ``import, protobuf`` / ``import, wire``: ``teachers.data.sources.base.convert`` with
  :class:`WomdAdapter` and that decoder, one process (framing and CRCs, decode, checks, lane
  graph and crops, Arrow encoding, zstd shards, manifest);

and checks that the two imports wrote the same bytes. Rates are records per CPU second of this
process (``time.process_time``), i.e. per core; each row keeps the run with the least CPU time of
``--repeats``. Ratios are against the protobuf row of the same kind in this run. Target: >= 20
records/s per core for ``import, wire``.

Usage::

    nice -n 15 .venv/bin/python bench/bench_womd_import.py --records 20
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")

from teachers.data.sources.base import convert  # noqa: E402
from teachers.data.sources.womd.adapter import Decoder, WomdAdapter, WomdConfig  # noqa: E402
from teachers.data.sources.womd.proto import scenario_class  # noqa: E402
from teachers.data.sources.womd.record import record_from_message  # noqa: E402
from teachers.data.sources.womd.tfrecord import iter_records, record_bytes  # noqa: E402
from teachers.data.sources.womd.wire import decode_scenario  # noqa: E402

SAMPLE = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "womd-sample"
          / "motion_data_one_scenario.tfrecord")
TARGET_PER_CORE = 20.0


def make_records(sample: Path, out_dir: Path, count: int) -> list[bytes]:
    """Write ``count`` copies of the sample's record (new scenario ids) in two files."""
    (data,) = list(iter_records(sample))
    sid = decode_scenario(data).scenario_id.encode()
    field = b"\x2a" + bytes([len(sid)]) + sid  # scenario_id (field 5), length-delimited
    if len(sid) > 127 or data.count(field) != 1:
        raise SystemExit(f"{sample}: cannot find its scenario_id field to rename copies")
    records = [data.replace(field, field[:2] + f"{i:0{len(sid)}x}".encode()[-len(sid):])
               for i in range(count)]
    half = (count + 1) // 2
    out_dir.mkdir(parents=True)
    for name, part in (("a.tfrecord", records[:half]), ("b.tfrecord", records[half:])):
        (out_dir / name).write_bytes(b"".join(record_bytes(r) for r in part))
    return records


def files(folder: Path) -> dict[str, bytes]:
    """Name -> bytes of every file of a shard set."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def timed(run: Callable[[], object]) -> tuple[float, float]:
    """Wall and CPU seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    run()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=20)
    parser.add_argument("--sample", type=Path, default=SAMPLE)
    parser.add_argument("--repeats", type=int, default=2,
                        help="keep the run with the least CPU time of this many")
    args = parser.parse_args()
    load_before = os.getloadavg()
    scenario = scenario_class()

    with tempfile.TemporaryDirectory(prefix="bench_womd_") as tmp:
        root = Path(tmp) / "in"
        records = make_records(args.sample.resolve(), root, args.records)
        outputs: dict[str, Path] = {}

        def imported(decoder: Decoder, tag: str) -> None:
            out = Path(tmp) / f"{decoder.value}-{tag}"
            convert(WomdAdapter(WomdConfig(root=root, decoder=decoder)), out)
            outputs[decoder.value] = out

        runs: dict[str, Callable[[str], object]] = {
            "protobuf parse": lambda _: [scenario.FromString(r) for r in records],
            "protobuf decoder": lambda _: [record_from_message(scenario.FromString(r))
                                           for r in records],
            "wire decode": lambda _: [decode_scenario(r) for r in records],
            "import, protobuf": lambda tag: imported(Decoder.PROTOBUF, tag),
            "import, wire": lambda tag: imported(Decoder.WIRE, tag),
        }
        # Warm up (imports, schema caches) on one record, untimed.
        decode_scenario(records[0])
        record_from_message(scenario.FromString(records[0]))
        imported(Decoder.WIRE, "warm")
        results: dict[str, tuple[float, float]] = {}
        for repeat in range(args.repeats):
            for name, run in runs.items():
                wall, cpu = timed(functools.partial(run, str(repeat)))
                best = results.get(name)
                results[name] = (wall, cpu) if best is None or cpu < best[1] else best
        same = files(outputs["wire"]) == files(outputs["protobuf"])
    load_after = os.getloadavg()

    n = len(records)
    baseline = {"protobuf parse": "protobuf parse", "protobuf decoder": "protobuf parse",
                "wire decode": "protobuf parse", "import, protobuf": "import, protobuf",
                "import, wire": "import, protobuf"}
    print(f"\n{n} records of {len(records[0]):,} bytes; load average (1, 5, 15 min) "
          f"{load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f} before, "
          f"{load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f} after\n")
    print(f"{'stage':18} {'wall s':>8} {'cpu s':>8} {'ms/rec':>8} {'rec/s':>8} "
          f"{'rec/s/core':>11} {'x protobuf':>11}")
    for name, (wall, cpu) in results.items():
        ratio = results[baseline[name]][1] / cpu
        print(f"{name:18} {wall:8.2f} {cpu:8.2f} {1e3 * cpu / n:8.1f} {n / wall:8.1f} "
              f"{n / cpu:11.1f} {ratio:10.1f}x")
    per_core = n / results["import, wire"][1]
    print(f"\nimport, wire: {per_core:.1f} records/s per core vs target {TARGET_PER_CORE:.0f}: "
          f"{'met' if per_core >= TARGET_PER_CORE else 'NOT met'}; "
          f"{results['import, protobuf'][1] / results['import, wire'][1]:.1f}x the protobuf "
          f"import; shards byte-identical: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
