r"""Check a CommonRoad train/val/test split for vehicles that sit in two splits.

Independent of the split it checks: it shares no code with ``teachers.data.sources`` (the
files are parsed by commonroad-io's own reader, candidates come from a scikit-learn ball tree
over raw speed profiles, and the shape is confirmed by an SVD Procrustes fit). For every window
of the val and test shard sets, the focal agent's whole trajectory (history + future, as the
shards hold it) is looked for among the obstacles of every *train* source file (and, for val,
of every test file): a window leaks when any ``--min-overlap-s`` stretch of it matches an
obstacle of another split's file under one rotation, translation and a scale within 10 %,
with a residual under 1 % of the stretch's own deviation from uniform motion (and at least
``--min-structure-m`` of that deviation: two cars cruising side by side are no evidence).

Usage::

    python bench/check_split_leaks.py --train runs/data/ngsim-train \
        --val runs/data/ngsim-val --test runs/data/ngsim-test

Prints one table (split pair, windows checked, windows found in the other split, the whole
trajectory found) and exits 1 if any window leaks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from sklearn.neighbors import BallTree

STEP_S = 0.1


def read_windows(shard_dir: Path) -> tuple[list[str], list[np.ndarray], set[str]]:
    """Window ids, focal ``[W, 2]`` trajectories (valid steps only) and the source files."""
    manifest = json.loads((shard_dir / "manifest.json").read_text())
    ids, tracks, files = [], [], set()
    for entry in manifest["shards"]:
        table = pq.read_table(shard_dir / entry["name"]).to_pylist()
        for row in table:
            files.add(row["source_file"])
            focal = next(t for t in row["tracks"] if t["track_id"] == row["focal_track_id"])
            xy = np.stack([np.asarray(focal["x"]), np.asarray(focal["y"])], axis=1)
            valid = np.asarray(focal["valid"], bool)
            ids.append(row["scenario_id"])
            tracks.append(xy[valid])
    return ids, tracks, files


def read_file_tracks(path: str) -> list[np.ndarray]:
    """Every dynamic obstacle's ``[P, 2]`` positions, resampled to 10 Hz (commonroad-io)."""
    from commonroad.common.file_reader import CommonRoadFileReader

    scenario, _ = CommonRoadFileReader(path).open()
    dt = float(scenario.dt)
    out = []
    for obstacle in scenario.dynamic_obstacles:
        states = [obstacle.initial_state]
        if obstacle.prediction is not None:
            states += list(obstacle.prediction.trajectory.state_list)
        t = np.array([s.time_step for s in states], np.float64) * dt
        xy = np.array([s.position for s in states], np.float64)
        if len(t) < 2:
            continue
        grid = np.arange(t[0], t[-1] + 1e-9, STEP_S)
        out.append(np.stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1])], 1))
    return out


def speed_profile(xy: np.ndarray) -> np.ndarray:
    """``[P - 1]`` step speeds, m/s."""
    return np.hypot(*np.diff(xy, axis=0).T) / STEP_S


def descriptors(speeds: np.ndarray, length: int) -> np.ndarray:
    """``[N, length + 1]`` per window: speeds over their mean, and the mean's log."""
    if len(speeds) < length:
        return np.zeros((0, length + 1))
    win = np.lib.stride_tricks.sliding_window_view(speeds, length)
    mean = win.mean(axis=1, keepdims=True)
    return np.concatenate([win / np.maximum(mean, 1e-6), np.log(np.maximum(mean, 1e-6))], 1)


def procrustes_residual_m(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """RMS residual of the best similarity fit a -> b (SVD, Kabsch-Umeyama), and its scale."""
    ca, cb = a - a.mean(0), b - b.mean(0)
    u, sig, vt = np.linalg.svd(ca.T @ cb)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.diag([1.0, d])
    rot = u @ fix @ vt
    var = float((ca ** 2).sum())
    scale = float((sig * np.diag(fix)).sum() / var) if var > 0 else 0.0
    res = cb - scale * ca @ rot
    return float(np.sqrt((res ** 2).sum(1).mean())), scale


def structure_m(a: np.ndarray) -> float:
    """RMS distance of a track from its least-squares constant-velocity line."""
    t = np.arange(len(a), dtype=np.float64)
    fit = np.polynomial.polynomial.polyfit(t, a, 1)  # [2, 2]
    line = fit[0][None, :] + t[:, None] * fit[1][None, :]
    return float(np.sqrt(((a - line) ** 2).sum(1).mean()))


def leaks(windows: list[np.ndarray], other_tracks: list[np.ndarray], min_points: int,
          min_structure_m: float, details: list[tuple[int, int, int, int, float, float, float]]
          | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per window: found in any of the other tracks (>= min_points), and found whole.

    ``details`` (if given) gets one ``(window, track, lag, points, residual_m, structure_m,
    scale)`` per match.
    """
    length = min_points - 1
    parts, owner, start = [], [], []
    for i, track in enumerate(other_tracks):
        d = descriptors(speed_profile(track), length)
        parts.append(d)
        owner += [i] * len(d)
        start += list(range(len(d)))
    found = np.zeros(len(windows), bool)
    whole = np.zeros(len(windows), bool)
    if not parts or not owner:
        return found, whole
    tree = BallTree(np.concatenate(parts), metric="chebyshev")
    owner_a, start_a = np.array(owner), np.array(start)
    for w, xy in enumerate(windows):
        d = descriptors(speed_profile(xy), length)
        for q in range(0, len(d), max(length // 2, 1)):
            if (d[q, :-1].std() < 0.01) or speed_profile(xy)[q:q + length].min() < 1.0:
                continue
            for hit in tree.query_radius(d[q:q + 1], r=0.03)[0]:
                track = other_tracks[owner_a[hit]]
                lag = int(start_a[hit]) - q
                lo, hi = max(0, -lag), min(len(xy), len(track) - lag)
                if hi - lo < min_points:
                    continue
                a, b = xy[lo:hi], track[lo + lag:hi + lag]
                s = structure_m(a)
                if s < min_structure_m:
                    continue
                err, scale = procrustes_residual_m(a, b)
                if abs(scale - 1) <= 0.1 and err <= 0.01 * s:
                    if details is not None and not found[w]:
                        details.append((w, int(owner_a[hit]), lag, hi - lo, err, s, scale))
                    found[w] = True
                    whole[w] |= hi - lo == len(xy)
            if whole[w]:
                break
    return found, whole


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--val", type=Path, required=True)
    parser.add_argument("--test", type=Path)
    parser.add_argument("--min-overlap-s", type=float, default=2.0)
    parser.add_argument("--min-structure-m", type=float, default=0.05)
    parser.add_argument("--details", action="store_true",
                        help="Print each leaking window, where it was found and the fit.")
    args = parser.parse_args(argv)
    sets = {"train": read_windows(args.train), "val": read_windows(args.val)}
    if args.test:
        sets["test"] = read_windows(args.test)
    cache: dict[str, list[np.ndarray]] = {}

    origin: list[str] = []

    def tracks_of(files: set[str]) -> list[np.ndarray]:
        out = []
        origin.clear()
        for f in sorted(files):
            if f not in cache:
                cache[f] = read_file_tracks(f)
            out += cache[f]
            origin.extend([Path(f).name] * len(cache[f]))
        return out

    shared_files = [(a, b) for a in sets for b in sets if a < b and sets[a][2] & sets[b][2]]
    pairs = [("val", "train")] + ([("test", "train"), ("test", "val")] if args.test else [])
    min_points = int(round(args.min_overlap_s / STEP_S)) + 1
    print(f"| windows of | looked for in files of | windows | found (>= {args.min_overlap_s:g} s) "
          "| whole |")
    print("|---|---|---|---|---|")
    bad = bool(shared_files)
    for split, other in pairs:
        details: list[tuple[int, int, int, int, float, float, float]] = []
        found, whole = leaks(sets[split][1], tracks_of(sets[other][2]), min_points,
                             args.min_structure_m, details)
        print(f"| {split} | {other} | {len(found)} | {int(found.sum())} | {int(whole.sum())} |")
        for w, track, lag, points, err, s, scale in details if args.details else []:
            print(f"  {split} {sets[split][0][w]} in {origin[track]} (lag {lag}, {points} "
                  f"points, residual {err:.2e} m, structure {s:.3f} m, scale {scale:.4f})")
        bad |= bool(found.any())
    for a, b in shared_files:
        print(f"{a} and {b} share source files: {sorted(sets[a][2] & sets[b][2])[:3]}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
