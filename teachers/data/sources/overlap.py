"""Vehicles recorded in more than one source file, found by their motion, and the file groups.

Recordings are often cut into files that overlap: in time (two files of one camera's hour) or
in space (two map sections of one recording, each holding the vehicles that cross it, under
ids of its own, in a frame of its own). A split by file name then puts one vehicle, at the same
moments, into train and test. This module finds such vehicles from the tracks alone and joins
the files that share one into groups (connected components), which a split can then keep
whole.

A *shared vehicle* is a pair of tracks of two files whose positions over a common stretch of at
least ``min_overlap_s`` agree after one similarity transform (rotation, translation and a scale
near 1: :func:`similarity_fit`), at one time lag. Two steps find them:

1. **Keys (cheap).** Every window of ``L = min_overlap_s / dt`` step speeds of a track run is
   described by its log-speed profile about its mean (the shape of the speed curve, which a
   rotation, a translation and a scale leave unchanged) and by its mean log speed (which a scale
   ``c`` shifts by ``log c``). Windows of other files within ``key_tolerance`` in every
   coordinate (the mean within ``log(1 + max_scale_change)``) are candidates, with the lag their
   start steps imply. Windows that carry no evidence give no key: any step slower than
   ``min_speed_mps`` (stop-and-wait profiles are alike for every queue) or a speed curve flatter
   than ``min_speed_spread`` (two cars cruising at one speed are alike too).
2. **Shape (the proof).** Each candidate (track pair, lag) is fitted over the whole time both
   tracks are valid under that lag, and where that fails over each ``min_overlap_s`` part of
   it (:func:`prove_shared`: a track that runs on past the copy, or whose ends one file
   smoothed apart, is still caught); it is a shared vehicle when a stretch lasts
   ``min_overlap_s``, the vehicle travels ``min_path_m`` over it, the fitted scale is within
   ``1 +- max_scale_change`` and the RMS residual is at most ``max_rmse_m`` *and* a small part
   (``max_relative_rmse``) of the stretch's own *structure*: the RMS distance of the track from
   the best uniform straight-line motion over the same steps, which must be at least
   ``min_structure_m``. Two cars cruising at one speed on a straight lane fit each other to
   millimetres over a few seconds, so closeness alone proves nothing; a copy of one vehicle
   fits to rounding error however its speed and heading wander, and that wandering is what
   tells it from another car. On the NGSIM recordings of ``../shared/data`` the copies fit to
   1e-14 m and the other candidates to 1e-3 .. 1e-1 m.

Shapes: ``F`` files, ``A`` tracks of a file over ``W`` steps, ``R`` runs (maximal stretches of
valid steps of one track), ``P`` points of a run, ``L`` speeds in a key window.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from teachers.errors import ConfigError, InvalidValueError


@dataclass(frozen=True)
class OverlapConfig:
    """When two tracks of two files are one vehicle.

    Attributes:
        min_overlap_s: Shortest common stretch that counts, seconds (also the key window).
        max_scale_change: Largest ``|scale - 1|`` of the fitted similarity transform (frames of
            overlapping map sections may differ by a few percent in scale).
        max_rmse_m: Largest RMS residual of the fit, metres (in the second file's frame).
        max_relative_rmse: Largest residual as a share of the stretch's structure (its RMS
            distance from uniform straight-line motion).
        min_structure_m: Least structure a stretch needs to prove anything, metres.
        rounding_m: A residual this small is accepted whatever the structure (coordinates
            stored rounded or re-projected: NGSIM copies fit to 1.6e-4 .. 1.9e-4 m).
        min_path_m: Least distance the vehicle travels over the common stretch, metres.
        min_speed_mps: A key window whose slowest step is slower than this gives no key.
        min_speed_spread: A key window whose log speeds vary by less than this (standard
            deviation) gives no key: a constant speed is no evidence.
        key_tolerance: Largest difference per key coordinate (log-speed units, about a
            relative speed difference) between candidate windows.
    """

    min_overlap_s: float = 2.0
    max_scale_change: float = 0.1
    max_rmse_m: float = 0.1
    max_relative_rmse: float = 0.003
    min_structure_m: float = 0.05
    rounding_m: float = 2e-4
    min_path_m: float = 10.0
    min_speed_mps: float = 1.0
    min_speed_spread: float = 0.01
    key_tolerance: float = 0.02

    def __post_init__(self) -> None:
        for name in ("min_overlap_s", "max_rmse_m", "max_relative_rmse", "key_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"overlap config: {name}={value!r}, expected a finite "
                                  "value > 0")
        for name in ("min_path_m", "min_speed_mps", "min_speed_spread", "min_structure_m",
                     "rounding_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"overlap config: {name}={value!r}, expected a finite "
                                  "value >= 0")
        if not (0 <= self.max_scale_change < 1):
            raise ConfigError(f"overlap config: max_scale_change={self.max_scale_change!r}, "
                              "expected a value in [0, 1)")


@dataclass(frozen=True)
class SharedTrack:
    """One vehicle found in two files.

    Attributes:
        file_a: Index of the first file (``file_a < file_b``).
        track_a: Row of the track in the first file's ``[A, W]`` arrays.
        file_b: Index of the second file.
        track_b: Row of the track in the second file.
        lag_steps: Step ``k`` of the first file's track is step ``k + lag_steps`` of the second.
        overlap_steps: Steps both are valid under that lag.
        scale: Fitted scale from the first file's frame to the second's.
        rotation_rad: Fitted rotation, in [-pi, pi).
        rmse_m: RMS residual of the fit, metres.
    """

    file_a: int
    track_a: int
    file_b: int
    track_b: int
    lag_steps: int
    overlap_steps: int
    scale: float
    rotation_rad: float
    rmse_m: float


@dataclass(frozen=True)
class SimilarityFit:
    """``dst ~ scale * R(rotation_rad) @ src + translation_m``, least squares (Umeyama).

    Attributes:
        scale: Scale factor (> 0; 0 for a degenerate source).
        rotation_rad: Rotation angle, in [-pi, pi).
        translation_m: ``[2]`` translation, metres.
        rmse_m: RMS distance between the transformed source and the target, metres.
    """

    scale: float
    rotation_rad: float
    translation_m: np.ndarray
    rmse_m: float


def similarity_fit(src_xy_m: np.ndarray, dst_xy_m: np.ndarray) -> SimilarityFit:
    """The least-squares similarity transform taking ``src`` onto ``dst`` (no reflection).

    Args:
        src_xy_m: ``[P, 2]`` points, metres.
        dst_xy_m: ``[P, 2]`` the same points in another frame.

    Returns:
        The fit (Umeyama 1991, restricted to proper rotations).

    Raises:
        InvalidValueError: Shapes differ, fewer than 2 points, or a value is not finite.
    """
    src = np.asarray(src_xy_m, np.float64)
    dst = np.asarray(dst_xy_m, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or src.shape[0] < 2:
        raise InvalidValueError(f"similarity_fit: expected two [P, 2] arrays with P >= 2, got "
                                f"{src.shape} and {dst.shape}")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise InvalidValueError("similarity_fit: points must be finite")
    # In complex form the best rotation-and-scale is one complex number z = sum(conj(a) b) / |a|^2
    # of the centred points a, b.
    za = src[:, 0] + 1j * src[:, 1]
    zb = dst[:, 0] + 1j * dst[:, 1]
    mean_a, mean_b = za.sum() / len(za), zb.sum() / len(zb)
    za, zb = za - mean_a, zb - mean_b
    var = float((za.real * za.real + za.imag * za.imag).sum())
    if var == 0.0:
        shift = mean_b - mean_a
        return SimilarityFit(0.0, 0.0, np.array([shift.real, shift.imag]),
                             math.sqrt(float((np.abs(zb) ** 2).mean())))
    z = complex((np.conj(za) * zb).sum()) / var
    residual = zb - z * za
    rotation = math.atan2(z.imag, z.real)
    if rotation >= math.pi:
        rotation -= 2 * math.pi
    shift = mean_b - z * mean_a
    rmse = math.sqrt(float((residual.real ** 2 + residual.imag ** 2).sum()) / len(za))
    return SimilarityFit(abs(z), rotation, np.array([shift.real, shift.imag]), rmse)


def _proves(src: np.ndarray, dst: np.ndarray, cfg: OverlapConfig) -> SimilarityFit | None:
    """The fit of one stretch where it proves one vehicle (see the module docstring)."""
    if float(np.linalg.norm(np.diff(src, axis=0), axis=1).sum()) < cfg.min_path_m:
        return None
    structure_m = uniform_motion_residual_m(src)
    if structure_m < cfg.min_structure_m:
        return None
    fit = similarity_fit(src, dst)
    allowed = max(cfg.max_relative_rmse * structure_m, cfg.rounding_m)
    if abs(fit.scale - 1.0) > cfg.max_scale_change or fit.rmse_m > cfg.max_rmse_m or \
            fit.rmse_m > allowed:
        return None
    return fit


def prove_shared(src_xy_m: np.ndarray, dst_xy_m: np.ndarray, min_points: int,
                 cfg: OverlapConfig) -> tuple[SimilarityFit, int] | None:
    """Whether two aligned stretches ``[P, 2]`` are one vehicle, and over how many steps.

    The whole common stretch is tried first; where it fails (one file's track runs on into
    another vehicle, or its ends were smoothed apart), every sub-stretch of ``min_points``
    points, half of that apart, is tried on its own.

    Returns:
        The best passing fit and the steps the passing stretches cover, or None.
    """
    whole = _proves(src_xy_m, dst_xy_m, cfg)
    if whole is not None:
        return whole, len(src_xy_m)
    best: SimilarityFit | None = None
    covered = np.zeros(len(src_xy_m), bool)
    for start in range(0, len(src_xy_m) - min_points + 1, max(min_points // 2, 1)):
        stop = start + min_points
        fit = _proves(src_xy_m[start:stop], dst_xy_m[start:stop], cfg)
        if fit is not None:
            covered[start:stop] = True
            if best is None or fit.rmse_m < best.rmse_m:
                best = fit
    return (best, int(covered.sum())) if best is not None else None


def uniform_motion_residual_m(xy_m: np.ndarray) -> float:
    """RMS distance of a track from the best uniform straight-line motion over its steps.

    Args:
        xy_m: ``[P, 2]`` positions at equal time steps, metres (P >= 2).

    Returns:
        The RMS residual of the least-squares fit ``p(t) = p0 + v t``, metres: 0 for a
        vehicle at constant velocity, growing with every change of speed or heading.
    """
    xy = np.asarray(xy_m, np.float64)
    t = np.arange(xy.shape[0], dtype=np.float64)
    t -= t.mean()
    centred = xy - xy.mean(axis=0)
    slope = (t @ centred) / max(float(t @ t), 1e-12)
    residual = centred - t[:, None] * slope[None, :]
    return math.sqrt(float((residual ** 2).sum()) / xy.shape[0])


def valid_runs(valid: np.ndarray, min_points: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of every maximal run of ``True`` of at least ``min_points``.

    Args:
        valid: ``[W]`` bool.
        min_points: Shortest run kept.

    Returns:
        Half-open step ranges, ascending.
    """
    padded = np.concatenate([[False], np.asarray(valid, bool), [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            if b - a >= min_points]


#: Lags fitted per pair of runs, the most voted first.
_LAGS_PER_PAIR = 3


@dataclass(frozen=True)
class _Run:
    file: int
    track: int
    start: int
    stop: int


def _keys(xy_m: np.ndarray, dt_s: float, window: int, cfg: OverlapConfig
          ) -> tuple[np.ndarray, np.ndarray]:
    """Key vectors of every window of one run, and the windows' first steps (run-relative).

    Args:
        xy_m: ``[P, 2]`` the run's positions.
        dt_s: Step, seconds.
        window: ``L``, speeds per key window.
        cfg: Evidence thresholds.

    Returns:
        ``[N, L + 1]`` keys (log-speed deviations, then the scaled mean log speed) and ``[N]``
        int64 first steps.
    """
    speed = np.linalg.norm(np.diff(xy_m, axis=0), axis=1) / dt_s
    count = speed.shape[0] - window + 1
    if count <= 0:
        return np.zeros((0, window + 1)), np.zeros(0, np.int64)
    windows = np.lib.stride_tricks.sliding_window_view(speed, window)  # [N, L]
    moving = windows.min(axis=1) >= max(cfg.min_speed_mps, 1e-9)
    logs = np.log(np.maximum(windows, 1e-9))
    mean = logs.mean(axis=1, keepdims=True)
    shape = logs - mean
    informative = shape.std(axis=1) >= cfg.min_speed_spread
    keep = moving & informative
    # The mean coordinate is scaled so that one tolerance covers the allowed scale change.
    mean_weight = cfg.key_tolerance / max(math.log1p(cfg.max_scale_change), 1e-12)
    keys = np.concatenate([shape, mean * mean_weight], axis=1)
    return keys[keep], np.flatnonzero(keep).astype(np.int64)


def find_shared_tracks(xy_m: Sequence[np.ndarray], valid: Sequence[np.ndarray], dt_s: float,
                       cfg: OverlapConfig | None = None) -> list[SharedTrack]:
    """Every pair of tracks of two different files that is one vehicle.

    Args:
        xy_m: ``F`` arrays ``[A, W, 2]`` of positions per file, metres (its own frame; ``A`` and
            ``W`` may differ by file).
        valid: ``F`` arrays ``[A, W]`` bool.
        dt_s: The step of every file, seconds (resample to one rate first).
        cfg: Thresholds (defaults: :class:`OverlapConfig`).

    Returns:
        The shared vehicles, sorted by (file_a, track_a, file_b, track_b, lag_steps): per pair
        of valid runs the lag with the smallest residual (a smooth track also fits itself a
        step or two off).

    Raises:
        InvalidValueError: Mismatched shapes, a non-positive ``dt_s`` or non-finite positions
            at valid steps.
    """
    cfg = cfg or OverlapConfig()
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise InvalidValueError(f"find_shared_tracks: dt_s={dt_s!r}, expected > 0")
    if len(xy_m) != len(valid):
        raise InvalidValueError(f"find_shared_tracks: {len(xy_m)} position arrays but "
                                f"{len(valid)} masks")
    window = max(int(math.ceil(cfg.min_overlap_s / dt_s - 1e-9)), 2)
    runs: list[_Run] = []
    key_parts, owner_parts, start_parts = [], [], []
    for f, (xy, mask) in enumerate(zip(xy_m, valid, strict=True)):
        xy, mask = np.asarray(xy, np.float64), np.asarray(mask, bool)
        if xy.ndim != 3 or xy.shape[2] != 2 or mask.shape != xy.shape[:2]:
            raise InvalidValueError(f"find_shared_tracks: file {f}: expected xy [A, W, 2] and "
                                    f"valid [A, W], got {xy.shape} and {mask.shape}")
        if not np.isfinite(xy[mask]).all():
            raise InvalidValueError(f"find_shared_tracks: file {f}: non-finite positions at "
                                    "valid steps")
        for a in range(xy.shape[0]):
            for start, stop in valid_runs(mask[a], window + 1):
                keys, starts = _keys(xy[a, start:stop], dt_s, window, cfg)
                if keys.shape[0]:
                    key_parts.append(keys)
                    owner_parts.append(np.full(keys.shape[0], len(runs), np.int64))
                    start_parts.append(starts + start)
                runs.append(_Run(f, a, start, stop))
    if not key_parts:
        return []
    keys = np.concatenate(key_parts)
    owner = np.concatenate(owner_parts)
    first = np.concatenate(start_parts)
    tree = cKDTree(keys)
    # Each run queries with windows half a window apart: a shared stretch of L + 1 points
    # holds at least one of them wherever both copies give keys.
    query = np.zeros(len(keys), bool)
    for r in np.unique(owner):
        rows = np.flatnonzero(owner == r)
        query[rows[::max(window // 2, 1)]] = True
    rows = np.flatnonzero(query)
    hits = tree.query_ball_point(keys[rows], r=cfg.key_tolerance, p=np.inf)
    counts = np.fromiter((len(h) for h in hits), np.int64, len(hits))
    if not counts.sum():
        return []
    mine = np.repeat(rows, counts)
    other = np.concatenate([np.asarray(h, np.int64) for h in hits if len(h)])
    run_file = np.array([r.file for r in runs], np.int64)
    own_a, own_b = owner[mine], owner[other]
    apart = run_file[own_a] != run_file[own_b]
    own_a, own_b = own_a[apart], own_b[apart]
    lag = first[other[apart]] - first[mine[apart]]
    # One orientation per pair: the run of the lower file first.
    swap = run_file[own_a] > run_file[own_b]
    own_a, own_b = np.where(swap, own_b, own_a), np.where(swap, own_a, own_b)
    lag = np.where(swap, -lag, lag)
    triples, votes = np.unique(np.stack([own_a, own_b, lag], axis=1), axis=0,
                               return_counts=True)
    # Per pair of runs, the lags most windows agree on (a smooth track also matches itself a
    # step or two off, and a long shared stretch votes many times for its lag).
    order = np.lexsort((triples[:, 2], -votes, triples[:, 1], triples[:, 0]))
    candidates: list[tuple[int, int, int]] = []
    last, taken = (-1, -1), 0
    for ra, rb, lag_steps in triples[order].tolist():
        taken = taken + 1 if (ra, rb) == last else 1
        last = (ra, rb)
        if taken <= _LAGS_PER_PAIR:
            candidates.append((ra, rb, lag_steps))
    # Per pair of runs the lag that fits best: a smooth track also fits itself a step off.
    best: dict[tuple[int, int], SharedTrack] = {}
    min_points = window + 1
    for ra, rb, lag in candidates:
        run_a, run_b = runs[ra], runs[rb]
        start = max(run_a.start, run_b.start - lag)
        stop = min(run_a.stop, run_b.stop - lag)
        if stop - start < min_points:
            continue
        src = np.asarray(xy_m[run_a.file], np.float64)[run_a.track, start:stop]
        dst = np.asarray(xy_m[run_b.file], np.float64)[run_b.track, start + lag:stop + lag]
        proof = prove_shared(src, dst, min_points, cfg)
        if proof is None:
            continue
        fit, steps = proof
        previous = best.get((ra, rb))
        if previous is None or fit.rmse_m < previous.rmse_m:
            best[(ra, rb)] = SharedTrack(run_a.file, run_a.track, run_b.file, run_b.track, lag,
                                         steps, fit.scale, fit.rotation_rad, fit.rmse_m)
    return sorted(best.values(), key=lambda s: (s.file_a, s.track_a, s.file_b, s.track_b,
                                                s.lag_steps))


@dataclass(frozen=True)
class FileGroups:
    """Files joined by the vehicles they share.

    Attributes:
        labels: ``[F]`` int64 group of each file; groups are numbered by their first file.
        shared_tracks: ``[G]`` int64 distinct track pairs that joined each group's files
            (0 for a file on its own).
    """

    labels: np.ndarray
    shared_tracks: np.ndarray


def group_files(num_files: int, shared: Sequence[SharedTrack],
                linked: Sequence[tuple[int, int]] = ()) -> FileGroups:
    """Connected components of the files under "shares a vehicle" (and ``linked`` pairs).

    Args:
        num_files: ``F``.
        shared: Shared vehicles (:func:`find_shared_tracks`).
        linked: Further pairs of file indices known to belong together (e.g. files of one
            recording by name).

    Returns:
        The groups.

    Raises:
        InvalidValueError: A file index outside ``[0, F)``.
    """
    parent = list(range(num_files))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    edges = [(s.file_a, s.file_b) for s in shared] + [tuple(p) for p in linked]
    for a, b in edges:
        if not (0 <= a < num_files and 0 <= b < num_files):
            raise InvalidValueError(f"group_files: file pair ({a}, {b}) outside [0, {num_files})")
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = [root(i) for i in range(num_files)]
    numbering: dict[int, int] = {}
    labels = np.array([numbering.setdefault(r, len(numbering)) for r in roots], np.int64)
    counts = np.zeros(len(numbering), np.int64)
    for pair in {(s.file_a, s.track_a, s.file_b, s.track_b) for s in shared}:
        counts[labels[pair[0]]] += 1
    return FileGroups(labels, counts)
