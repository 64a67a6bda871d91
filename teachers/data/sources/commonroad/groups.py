"""Which CommonRoad files belong together: one recording, found by name and by shared vehicles.

Files of one site and map number (``USA_US101-22`` of ``USA_US101-22_1_T-1.xml``) cut
overlapping time windows of one recording. Files of *other* map numbers can be overlapping map
sections of the same recording, holding the same vehicles at the same moments under other ids
and in other frames (on NGSIM US-101, e.g. 19 with 20 and 25). :func:`analyse_files` reads every
input file once, counts the windows each gives and finds the vehicles they share
(:func:`teachers.data.sources.overlap.find_shared_tracks`); :func:`file_groups` joins the name
groups that share a vehicle into one group each (connected components) and splits those per
site, keeping the most alike of several stratified draws
(:func:`teachers.data.sources.splits.assign_balanced`).

The analysis depends only on the files' bytes and the settings that change what is read, so
it is cached as JSON under ``$TEACHERS_CACHE_DIR`` (default ``~/.cache/teachers``), keyed by
their sha256: the train, val and test imports of one input set read the files once between
them.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teachers.data.formats.shards import atomic_write_json, file_sha256
from teachers.data.sources.commonroad.reader import read_commonroad_file
from teachers.data.sources.overlap import (
    OverlapConfig,
    SharedTrack,
    find_shared_tracks,
    group_files,
)
from teachers.data.sources.splits import Balance, Split, assign_balanced
from teachers.errors import InvalidValueError

logger = logging.getLogger(__name__)

#: Bumped when the analysis changes for the same inputs (invalidates cached analyses).
ANALYSIS_VERSION = 3


def file_group(path: Path) -> str:
    """Site and map number of a CommonRoad file: its stem up to the second underscore.

    ``USA_US101-22_1_T-1.xml`` -> ``USA_US101-22``; a stem with fewer underscores is its own
    group.
    """
    return "_".join(path.stem.split("_")[:2])


def window_starts(valid: np.ndarray, window_steps: int, stride_steps: int) -> np.ndarray:
    """Start indices of the windows of one track.

    Args:
        valid: ``[W]`` bool observation mask.
        window_steps: W, steps every window needs, all valid.
        stride_steps: Steps between consecutive starts within one valid run.

    Returns:
        ``[K]`` int64 indices into ``valid``, ascending; each run of ``R >= W`` valid steps
        starting at ``a`` contributes ``a, a + stride, ...`` while the window fits the run.
    """
    padded = np.concatenate([[False], np.asarray(valid, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts: list[np.ndarray] = []
    for run_start, run_end in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        if run_end - run_start >= window_steps:
            starts.append(np.arange(run_start, run_end - window_steps + 1, stride_steps))
    return np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, np.int64)

def file_site(path: Path) -> str:
    """The site of a CommonRoad file: its group without the map number.

    ``USA_US101-22_1_T-1.xml`` -> ``USA_US101``; ``odd.xml`` -> ``odd``.
    """
    return file_group(path).rsplit("-", 1)[0]


@dataclass(frozen=True)
class FileAnalysis:
    """What the split needs to know of every input file.

    Attributes:
        names: ``F`` file names, in input order.
        windows: ``F`` windows each file gives with the import's window settings.
        shared: Vehicles found in two files (indices into ``names``).
        speeds_mps: ``F`` tuples, one per file: the focal speed at the last history step of
            each of its windows, m/s (rounded to mm/s; ``len == windows[f]``).
    """

    names: tuple[str, ...]
    windows: tuple[int, ...]
    shared: tuple[SharedTrack, ...]
    speeds_mps: tuple[tuple[float, ...], ...]

    def to_json(self) -> dict[str, Any]:
        """A JSON-able form (:meth:`from_json` reads it back)."""
        return {"version": ANALYSIS_VERSION, "names": list(self.names),
                "windows": list(self.windows),
                "shared": [dataclasses.astuple(s) for s in self.shared],
                "speeds_mps": [list(v) for v in self.speeds_mps]}

    @classmethod
    def from_json(cls, obj: Any, where: str) -> FileAnalysis:
        """Read :meth:`to_json`'s form back.

        Raises:
            InvalidValueError: Not an analysis of this version.
        """
        try:
            if obj["version"] != ANALYSIS_VERSION:
                raise InvalidValueError(f"{where}: analysis version {obj['version']}, expected "
                                        f"{ANALYSIS_VERSION}")
            names = tuple(str(n) for n in obj["names"])
            windows = tuple(int(w) for w in obj["windows"])
            shared = tuple(SharedTrack(int(a), int(ta), int(b), int(tb), int(lag), int(n),
                                       float(sc), float(rot), float(err))
                           for a, ta, b, tb, lag, n, sc, rot, err in obj["shared"])
            speeds = tuple(tuple(float(x) for x in v) for v in obj["speeds_mps"])
        except (KeyError, TypeError, ValueError) as err:
            raise InvalidValueError(f"{where}: not a CommonRoad file analysis ({err})") from err
        sizes_ok = len(windows) == len(names) == len(speeds) and all(
            len(v) == w for v, w in zip(speeds, windows, strict=True))
        if not sizes_ok or any(not (0 <= s.file_a < len(names) and 0 <= s.file_b < len(names))
                               for s in shared):
            raise InvalidValueError(f"{where}: inconsistent CommonRoad file analysis")
        return cls(names, windows, shared, speeds)


def window_speeds(xy_m: np.ndarray, starts: np.ndarray, history_steps: int,
                  dt_s: float) -> np.ndarray:
    """Focal speed at the last history step of each window of one track, m/s.

    Args:
        xy_m: ``[W, 2]`` positions of the track, metres.
        starts: ``[K]`` window starts (:func:`window_starts`).
        history_steps: M >= 2; the last history step is ``start + M - 1``.
        dt_s: Step, seconds.

    Returns:
        ``[K]`` float64 speeds from the last position difference (as the make-up measures).
    """
    last = np.asarray(starts, np.int64) + history_steps - 1
    step = np.asarray(xy_m, np.float64)[last] - np.asarray(xy_m, np.float64)[last - 1]
    return np.hypot(step[:, 0], step[:, 1]) / dt_s


def _read_one(path: Path, time_step_s: float, sample_rate_hz: float, focal_types: tuple[str, ...],
              window_steps: int, stride_steps: int, history_steps: int
              ) -> tuple[float, np.ndarray, np.ndarray, tuple[float, ...]]:
    """One file's step, positions, valid mask and window speeds (a picklable worker)."""
    record = read_commonroad_file(path, time_step_s=time_step_s, sample_rate_hz=sample_rate_hz)
    wanted = set(focal_types)
    speeds = [window_speeds(record.xy_m[i], window_starts(record.valid[i], window_steps,
                                                          stride_steps),
                            history_steps, record.dt_s)
              for i, kind in enumerate(record.object_types) if kind in wanted]
    flat = np.concatenate(speeds) if speeds else np.zeros(0)
    return record.dt_s, record.xy_m, record.valid, tuple(round(float(v), 3) for v in flat)


def cache_dir() -> Path:
    """Where analyses are cached: ``$TEACHERS_CACHE_DIR``, else ``~/.cache/teachers``."""
    return Path(os.environ.get("TEACHERS_CACHE_DIR") or Path.home() / ".cache" / "teachers")


def analysis_key(files: Sequence[Path], settings: dict[str, Any]) -> str:
    """sha256 of the files' names and bytes and of the settings that change the analysis."""
    h = hashlib.sha256(json.dumps({"version": ANALYSIS_VERSION, "settings": settings},
                                  sort_keys=True).encode())
    for path in files:
        h.update(path.name.encode() + b"\0" + file_sha256(path).encode())
    return h.hexdigest()


def analyse_files(files: Sequence[Path], *, time_step_s: float, sample_rate_hz: float,
                  focal_types: tuple[str, ...], window_steps: int, stride_steps: int,
                  history_steps: int, overlap: OverlapConfig, workers: int = 1,
                  use_cache: bool = True
                  ) -> FileAnalysis:
    """Read every file once: its window count and the vehicles it shares with the others.

    Args:
        files: The input files, in a fixed order.
        time_step_s: Override of the files' time step (0: their own), as the import reads.
        sample_rate_hz: The rate the import resamples to.
        focal_types: Object types that can be focal (for the window counts).
        window_steps: Steps of one window.
        stride_steps: Steps between window starts.
        history_steps: Observed steps of a window (the speed covariate is at its last).
        overlap: When two tracks are one vehicle.
        workers: Processes reading files (the result does not depend on it).
        use_cache: Read and write the analysis cache (:func:`cache_dir`).

    Returns:
        The analysis.
    """
    settings = {"time_step_s": time_step_s, "sample_rate_hz": sample_rate_hz,
                "focal_types": list(focal_types), "window_steps": window_steps,
                "stride_steps": stride_steps, "history_steps": history_steps,
                "overlap": dataclasses.asdict(overlap)}
    cached = cache_dir() / f"commonroad-groups-{analysis_key(files, settings)[:32]}.json"
    if use_cache and cached.is_file():
        try:
            return FileAnalysis.from_json(json.loads(cached.read_text()), str(cached))
        except (OSError, ValueError, InvalidValueError) as err:
            logger.warning("%s: unreadable cached analysis (%s); recomputing it", cached, err)
    read = functools.partial(_read_one, time_step_s=time_step_s, sample_rate_hz=sample_rate_hz,
                             focal_types=focal_types, window_steps=window_steps,
                             stride_steps=stride_steps, history_steps=history_steps)
    if workers > 1 and len(files) > 1:
        from joblib import Parallel, delayed

        results = list(Parallel(n_jobs=min(workers, len(files)))(
            delayed(read)(path) for path in files))
    else:
        results = [read(path) for path in files]
    shared: list[SharedTrack] = []
    # Tracks can only be compared at one step; files read at another rate are compared
    # among themselves.
    steps = sorted({round(r[0], 9) for r in results})
    for step in steps:
        index = [i for i, r in enumerate(results) if round(r[0], 9) == step]
        found = find_shared_tracks([results[i][1] for i in index],
                                   [results[i][2] for i in index], step, overlap)
        shared += [dataclasses.replace(s, file_a=index[s.file_a], file_b=index[s.file_b])
                   for s in found]
    shared.sort(key=lambda s: (s.file_a, s.track_a, s.file_b, s.track_b, s.lag_steps))
    analysis = FileAnalysis(tuple(p.name for p in files), tuple(len(r[3]) for r in results),
                            tuple(shared), tuple(r[3] for r in results))
    if use_cache:
        try:
            atomic_write_json(cached, analysis.to_json())
        except OSError as err:
            logger.warning("%s: could not cache the file analysis (%s)", cached, err)
    return analysis


@dataclass(frozen=True)
class Component:
    """Files that stay in one split.

    Attributes:
        files: The file names it holds, sorted.
        groups: The name groups (site and map number) of those files, sorted.
        site: Its site (of most of its windows).
        windows: Windows its files give.
        shared_tracks: Distinct track pairs of different files that joined it.
        split: The split it is assigned to.
    """

    files: tuple[str, ...]
    groups: tuple[str, ...]
    site: str
    windows: int
    shared_tracks: int
    split: Split

    def to_json(self) -> dict[str, Any]:
        """The form recorded in a shard set's manifest."""
        return {"files": list(self.files), "groups": list(self.groups), "site": self.site,
                "windows": self.windows,
                "shared_tracks": self.shared_tracks, "split": self.split.value}


@dataclass(frozen=True)
class GroupSplit:
    """The components of an input set and how they were split.

    Attributes:
        components: The components, sorted by their first file.
        draws: Stratified assignments tried (:func:`~teachers.data.sources.splits.assign_balanced`).
        draw: The one kept.
        balance: Its balance (lower is more alike).
    """

    components: list[Component]
    draws: int
    draw: int
    balance: Balance

    def to_json(self) -> dict[str, Any]:
        """What a manifest records of the draw (the components are recorded apart)."""
        return {"draws": self.draws, "draw": self.draw,
                "imbalance": round(self.balance.score, 6)}


def file_groups(files: Sequence[Path], analysis: FileAnalysis, val_fraction: float,
                test_fraction: float, seed: int, by_name: bool = False, draws: int = 64
                ) -> GroupSplit:
    """Join files by shared vehicles (and by name), and split the components per site.

    Args:
        files: The files the analysis was made of, in its order.
        analysis: :func:`analyse_files` of them.
        val_fraction: Share of each site's windows for validation.
        test_fraction: Share for test.
        seed: Seed of the draws.
        by_name: Also join files of one site and map number.
        draws: Stratified assignments drawn; the one whose splits look most alike on site,
            focal speed and slow share is kept (1: the stratified assignment at ``seed``).

    Returns:
        The components and the draw kept.
    """
    first_of: dict[str, int] = {}
    linked = [(first_of.setdefault(file_group(p), i), i) for i, p in enumerate(files)] \
        if by_name else []
    joined = group_files(len(files), analysis.shared, linked)
    count = len(joined.shared_tracks)
    members: list[list[int]] = [[] for _ in range(count)]
    for i, label in enumerate(joined.labels.tolist()):
        members[label].append(i)
    sites, speeds = [], []
    for rows in members:
        per_site: dict[str, int] = {}
        for i in rows:
            per_site[file_site(files[i])] = per_site.get(file_site(files[i]), 0) + \
                analysis.windows[i]
        sites.append(max(sorted(per_site), key=lambda s: per_site[s]))
        speeds.append(np.array([v for i in rows for v in analysis.speeds_mps[i]], np.float64))
    # Components are numbered by their first file; order them by name so the assignment does
    # not depend on the order the files were given in.
    order = sorted(range(count), key=lambda c: sorted(files[i].name for i in members[c]))
    splits, draw, balance = assign_balanced([sites[c] for c in order],
                                            [speeds[c] for c in order], val_fraction,
                                            test_fraction, seed, draws)
    components = [Component(tuple(sorted(files[i].name for i in members[c])),
                            tuple(sorted({file_group(files[i]) for i in members[c]})),
                            sites[c], int(speeds[c].size), int(joined.shared_tracks[c]), split)
                  for c, split in zip(order, splits, strict=True)]
    return GroupSplit(components, draws, draw, balance)
