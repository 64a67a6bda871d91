"""Benchmark: import the full NGSIM CommonRoad folder, against plain commonroad-io reads.

Runs, in one process and on the same files and worker count:

1. baseline: commonroad-io's XML reader, ``XMLFileReader(path).open()`` (what
   ``CommonRoadFileReader(path).open()`` runs for XML), on every file and nothing else, so the
   table shows what our conversion adds on top of the library's own parsing;
2. ``teachers data import commonroad`` equivalent: read, check, cut windows, write shards to a
   temporary directory.

Then prints files, windows, seconds, windows/s, focal vehicles, an estimate of distinct
vehicles (files of one group repeat vehicles under new ids: vehicles that share a run of 10
identical non-constant speeds within a group are counted once), and the train/val groups.

Usage::

    .venv/bin/python bench/bench_ngsim_import.py [--data ../shared/data/ngsim-commonroad]
        [--workers 2] [--keep OUT_DIR]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from teachers.data.formats.shards import iter_scenarios
from teachers.data.sources.base import convert
from teachers.data.sources.commonroad.adapter import CommonRoadAdapter, CommonRoadConfig
from teachers.data.sources.commonroad.groups import file_group
from teachers.data.sources.splits import Split

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO_ROOT / ".." / "shared" / "data" / "ngsim-commonroad"
SPEED_GRAM = 10


def read_only(path: Path) -> int:
    # Not commonroad.common.file_reader: it also imports the protobuf reader, whose generated
    # code fails under protobuf > 3.20.
    from commonroad.common.reader.file_reader_xml import XMLFileReader

    scenario, _ = XMLFileReader(str(path)).open()
    return len(scenario.dynamic_obstacles)


def baseline_seconds(files: list[Path], workers: int) -> tuple[float, int]:
    start = time.perf_counter()
    if workers == 1:
        counts = [read_only(p) for p in files]
    else:
        counts = list(Parallel(n_jobs=workers)(delayed(read_only)(p) for p in files))
    return time.perf_counter() - start, sum(counts)


def distinct_vehicles(out_dir: Path) -> tuple[int, dict[str, int]]:
    """Focal vehicles after merging those that share a run of speeds within a group."""
    speeds: dict[tuple[str, str, str], dict[int, float]] = defaultdict(dict)
    windows_per_split_group: dict[str, int] = defaultdict(int)
    for sc in iter_scenarios(out_dir):
        group = sc.source_ids["group"]
        windows_per_split_group[group] += 1
        key = (group, sc.source_ids["file"], sc.focal_track_id)
        speed = np.hypot(*sc.velocity_mps[sc.focal_index].T.astype(np.float64))
        start = sc.source_ids["start_step"]
        for k, v in enumerate(np.round(speed, 3).tolist()):
            speeds[key][start + k] = v
    parent = {key: key for key in speeds}

    def root(key: tuple[str, str, str]) -> tuple[str, str, str]:
        while parent[key] != key:
            parent[key] = parent[parent[key]]
            key = parent[key]
        return key

    owner: dict[tuple[str, tuple[float, ...]], tuple[str, str, str]] = {}
    for key, by_step in speeds.items():
        steps = sorted(by_step)
        values = [by_step[s] for s in steps]
        for i in range(len(values) - SPEED_GRAM + 1):
            if steps[i + SPEED_GRAM - 1] - steps[i] != SPEED_GRAM - 1:
                continue
            gram = tuple(values[i:i + SPEED_GRAM])
            if max(gram) < 0.5 or len(set(gram)) < 3:
                continue  # standing or cruising at a constant speed: not distinctive
            seen = owner.setdefault((key[0], gram), key)
            if seen != key:
                parent[root(key)] = root(seen)
    return len({root(key) for key in speeds}), dict(windows_per_split_group)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--keep", type=Path, default=None, help="Write the shards here.")
    args = parser.parse_args()
    os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")
    logging.disable(logging.WARNING)  # commonroad-io warns about one unknown scenario tag

    config = CommonRoadConfig()
    adapter = CommonRoadAdapter([args.data], config, workers=args.workers)
    files = adapter.input_files()

    base_s, num_obstacles = baseline_seconds(files, args.workers)
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.keep or Path(tmp) / "ngsim"
        start = time.perf_counter()
        manifest = convert(adapter, out_dir, overwrite=True)
        ours_s = time.perf_counter() - start
        distinct, windows_by_group = distinct_vehicles(out_dir)

    stats = adapter.stats
    windows = manifest["num_rows"]
    split_of = adapter.groups
    groups_train = sum(s is Split.TRAIN for s in split_of.values())
    groups_val = sum(s is Split.VAL for s in split_of.values())
    windows_val = sum(n for g, n in windows_by_group.items() if split_of[g] is Split.VAL)
    files_val = sum(split_of[file_group(p)] is Split.VAL for p in files)

    print(f"NGSIM CommonRoad import: {args.data.resolve()}, workers={args.workers}, "
          f"W={config.window_steps} steps, stride {config.stride_steps}")
    print(f"{'stage':44s} {'files':>6s} {'windows':>8s} {'seconds':>8s} {'windows/s':>10s}")
    print(f"{'baseline: commonroad-io open() only':44s} {len(files):6d} {'-':>8s} "
          f"{base_s:8.1f} {'-':>10s}")
    print(f"{'teachers import (read+check+windows+shards)':44s} {stats.files:6d} {windows:8d} "
          f"{ours_s:8.1f} {windows / ours_s:10.1f}")
    print(f"overhead over the baseline: {ours_s - base_s:+.1f} s ({ours_s / base_s:.2f}x)")
    print(f"dynamic obstacles read: {stats.obstacles} (baseline counted {num_obstacles})")
    print(f"focal vehicles (file, obstacle id): {stats.focal_vehicles}; distinct vehicles "
          f"(est., merged across files of a group): {distinct}")
    print(f"files without any window: {len(stats.files_without_windows)} of {stats.files}")
    print(f"groups: {len(split_of)} = {groups_train} train + {groups_val} val "
          f"(val_fraction {config.val_fraction}, seed {config.split_seed}); val holds "
          f"{files_val} files, {windows_val} windows; train {len(files) - files_val} files, "
          f"{windows - windows_val} windows")


if __name__ == "__main__":
    main()
