"""Scenario features with the lane cutting as first written against today's, in one run.

``teachers.data.view.features.cut_polyline`` (most of a scenario's feature time) was first
written as ``np.stack`` of two ``np.interp`` over a fresh ``np.linspace(0, 1, P)`` per lane;
since 2026-12-25 it makes the unit steps once per ``P`` and writes both coordinates in place,
and ``scenario_features`` builds the frame's rotation once per scenario. This builds every
scenario's features of each shard set twice, interleaved ``--repeat`` times: with
:func:`cut_polyline_as_written_first` patched in (the baseline, ratio 1.00; the rotation hoist
is in both) and as the package does now. It checks that both give the same bytes and prints
the median wall time of each. Every training run, prediction and evaluation builds these
features of its shard sets once.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_features.py SHARDS [SHARDS ...] [--repeat 3]``
(for example ``runs/ablate-ngsim/data/val-full runs/demo/data/train``).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from unittest import mock

import numpy as np

from teachers.data.formats.shards import iter_scenarios
from teachers.data.view import features


def cut_polyline_as_written_first(line_m: np.ndarray, piece_m: float,
                                  num_points: int) -> np.ndarray:
    """``cut_polyline`` as first written: ``[L, num_points, 2]`` pieces (the baseline)."""
    seg = np.linalg.norm(np.diff(line_m, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n_pieces = max(1, int(np.ceil(arc[-1] / piece_m)))
    bounds = np.linspace(0.0, arc[-1], n_pieces + 1)
    t = bounds[:-1, None] + (bounds[1:] - bounds[:-1])[:, None] * np.linspace(0, 1, num_points)
    return np.stack([np.interp(t, arc, line_m[:, 0]), np.interp(t, arc, line_m[:, 1])], axis=-1)


def _build(scenarios: list, cfg: features.FeatureConfig) -> tuple[float, list[dict]]:
    started = time.perf_counter()
    out = [features.scenario_features(sc, cfg) for sc in scenarios]
    return time.perf_counter() - started, out


def _same(a: list[dict], b: list[dict]) -> bool:
    return all(x.keys() == y.keys() and all(x[k].dtype == y[k].dtype
                                            and x[k].tobytes() == y[k].tobytes() for k in x)
               for x, y in zip(a, b, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", nargs="+", type=Path)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    cfg = features.FeatureConfig()
    print("| shard set | scenarios | lanes per scenario | first written s | now s | ratio "
          "| same bytes |")
    print("|---|---|---|---|---|---|---|")
    for path in args.shards:
        scenarios = list(iter_scenarios(path))
        lanes = np.mean([len(sc.lanes.centerlines_m) for sc in scenarios])
        first, now, same = [], [], True
        for _ in range(args.repeat):
            with mock.patch.object(features, "cut_polyline", cut_polyline_as_written_first):
                seconds, want = _build(scenarios, cfg)
            first.append(seconds)
            seconds, got = _build(scenarios, cfg)
            now.append(seconds)
            same = same and _same(want, got)
        a, b = statistics.median(first), statistics.median(now)
        print(f"| {path} | {len(scenarios)} | {lanes:.0f} | {a:.2f} | {b:.2f} | {b / a:.2f}x "
              f"| {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
