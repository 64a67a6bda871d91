"""CommonRoad adapter: the tracks of CommonRoad XML files cut into forecasting windows, by split.

Files are read by :mod:`teachers.data.sources.commonroad.reader` (tracks over the file's steps and a
:class:`~teachers.data.view.lanes.LaneGraph` of its lanelets).

Windows. A focal-type obstacle (see :data:`FOCAL_OBJECT_TYPES`) valid on ``W = M + T + extra``
consecutive steps (:class:`~teachers.data.sources.base.WindowConfig`) gives a window starting at the
first step of each of its valid runs and every ``stride_steps`` after it while the window fits
the run: a run of ``R >= W`` steps gives ``(R - W) // stride + 1`` windows. Other agents are
kept when valid at any history step of the window; tracks are cropped to the window, focal
agent first, then by obstacle id. Lanes are those whose centerline passes within
``lane_radius_m`` of the focal agent's last observed position; references to lanes cropped
away are dropped.

Splits. Files that share site and map number (``USA_US101-22`` of ``USA_US101-22_1_T-1.xml``)
cut overlapping time windows of one recording, and files of other map numbers can be
overlapping map sections of it that hold the same vehicles at the same moments. By default
(``grouping`` vehicles) such files are joined into one group: name groups, plus every pair of
files that share a vehicle by its motion (:mod:`teachers.data.sources.commonroad.groups`,
reading all input files once, cached); the groups are split per site, each site giving each
split its fraction of its windows (:func:`teachers.data.sources.splits.assign_stratified`,
seeded by ``split_seed``). ``grouping`` name keeps the earlier split by name groups alone: the
sorted groups are permuted with ``split_seed``, the first ``round(val_fraction * groups)`` are
validation, the next ``round(test_fraction * groups)`` test, the rest train. Either way the
assignment depends only on the input files and the settings, not on the split imported, and
it is stored in the config (the manifest), with the joined groups and their shared tracks.

A file without any dynamic obstacle of a focal type is an :class:`EmptyInputError`. A file
whose vehicles are all shorter than a window gives no windows, which is common in real data
(45 of the 137 NGSIM files): it is counted in :attr:`CommonRoadAdapter.stats`, and an import
that gives no window at all is a :class:`TrackTooShortError`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import logging
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teachers.data.formats.scenario import OBJECT_TYPES, Scenario
from teachers.data.sources.base import SourceAdapter, WindowConfig
from teachers.data.sources.commonroad.groups import (
    Component,
    GroupSplit,
    analyse_files,
    file_group,
    file_groups,
    window_starts,
)
from teachers.data.sources.commonroad.reader import CommonRoadFile, read_commonroad_file
from teachers.data.sources.overlap import OverlapConfig
from teachers.data.sources.splits import Split
from teachers.errors import (
    ConfigError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    TrackTooShortError,
)

logger = logging.getLogger(__name__)

#: Object types that can be the focal agent of a window ("every vehicle").
FOCAL_OBJECT_TYPES: tuple[str, ...] = ("vehicle", "bus", "truck", "motorcyclist")


class Grouping(enum.Enum):
    """What keeps files together in one split.

    ``VEHICLES`` (the default): files that share a vehicle (found by its motion,
    :mod:`teachers.data.sources.overlap`) are one group, whatever their names; the groups are
    split per site. ``NAME_AND_VEHICLES``: those groups joined further by site and map number
    (coarser: on NGSIM all of a Lankershim map is then one group). ``NAME``: site and map
    number only, one permutation of all groups (sets made before shared vehicles were looked
    for; on NGSIM it puts the same vehicles into train and test).
    """

    VEHICLES = "vehicles"
    NAME_AND_VEHICLES = "name+vehicles"
    NAME = "name"


@dataclass(frozen=True)
class CommonRoadConfig(WindowConfig):
    """Settings of the CommonRoad import: the window settings plus these, each changing the output.

    Attributes:
        split: Which group split to convert.
        val_fraction: Fraction of groups that form the validation split, in [0, 1].
        test_fraction: Fraction of groups that form the held-out test split, in [0, 1]
            (0: no test split, the assignment made before test splits existed).
        split_seed: Seed of the group permutation (``grouping`` vehicles: of the draws).
        split_draws: Stratified assignments drawn with shared vehicles (``grouping``
            vehicles): the one whose splits look most alike on site shares, focal speed and
            slow share is kept (:func:`teachers.data.sources.splits.assign_balanced`); 1 keeps
            the stratified assignment at ``split_seed``.
        grouping: What keeps files together in one split (:class:`Grouping`).
        overlap: When two tracks of two files are one vehicle (``grouping`` vehicles).
        focal_types: Object types that can be focal (entries of ``OBJECT_TYPES``).
        time_step_s: Override of every file's stated ``timeStepSize``, seconds (0: the
            file's own, after checking it against the recorded motion, see
            :mod:`teachers.data.sources.timing`).
        sample_rate_hz: Rate of the shard set; a file recorded at another rate is resampled
            to it (a coarser one is refused), so M, T and the stride are steps of this rate.
    """

    split: Split = Split.ALL
    val_fraction: float = 0.2
    test_fraction: float = 0.0
    split_seed: int = 0
    split_draws: int = 64
    grouping: Grouping = Grouping.VEHICLES
    overlap: OverlapConfig = OverlapConfig()
    focal_types: tuple[str, ...] = FOCAL_OBJECT_TYPES
    time_step_s: float = 0.0
    sample_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        """Check the window settings and every import setting.

        Raises:
            ConfigError: A setting is out of range or of the wrong type.
        """
        super().__post_init__()
        if not 0.0 <= self.val_fraction <= 1.0:
            raise ConfigError(f"commonroad config: val_fraction={self.val_fraction}, expected a "
                              "number in [0, 1]")
        if not 0.0 <= self.test_fraction <= 1.0 - self.val_fraction:
            raise ConfigError(f"commonroad config: test_fraction={self.test_fraction}, expected "
                              f"a number in [0, 1 - val_fraction={1.0 - self.val_fraction:g}]")
        if not isinstance(self.split, Split):
            raise ConfigError(f"commonroad config: split={self.split!r}, expected one of "
                              f"{[s.value for s in Split]}")
        if not (isinstance(self.split_draws, int) and 1 <= self.split_draws <= 100_000):
            raise ConfigError(f"commonroad config: split_draws={self.split_draws!r}, expected "
                              "an int in [1, 100000]")
        if not isinstance(self.grouping, Grouping):
            raise ConfigError(f"commonroad config: grouping={self.grouping!r}, expected one "
                              f"of {[g.value for g in Grouping]}")
        if not (math.isfinite(self.time_step_s) and 0.0 <= self.time_step_s <= 10.0):
            raise ConfigError(f"commonroad config: time_step_s={self.time_step_s}, expected 0 "
                              "(the file's) or a time step in (0, 10] seconds")
        if not (math.isfinite(self.sample_rate_hz) and 0.1 <= self.sample_rate_hz <= 1000.0):
            raise ConfigError(f"commonroad config: sample_rate_hz={self.sample_rate_hz}, "
                              "expected a rate in [0.1, 1000] Hz")
        unknown = sorted(set(self.focal_types) - set(OBJECT_TYPES))
        if unknown or not self.focal_types:
            raise ConfigError(f"commonroad config: focal_types={self.focal_types}, expected a "
                              f"non-empty subset of {OBJECT_TYPES}")


# ----------------------------------------------------------------------------- pure helpers


def assign_groups(groups: Iterable[str], val_fraction: float, seed: int,
                  test_fraction: float = 0.0) -> dict[str, Split]:
    """Deterministic train/val/test assignment of groups.

    The sorted groups are permuted with ``seed``; the first ``round(val_fraction * G)`` are
    validation, the next ``round(test_fraction * G)`` test, the rest train. The validation
    groups do not depend on ``test_fraction``.

    Args:
        groups: Group names (repeats are ignored; the order does not matter).
        val_fraction: Fraction of groups that go to validation, in [0, 1].
        seed: Seed of the permutation of the sorted groups.
        test_fraction: Fraction of groups that go to test, in [0, 1 - val_fraction].

    Returns:
        Group -> ``Split.TRAIN``, ``Split.VAL`` or ``Split.TEST``. Each split whose fraction is
        in (0, 1) gets at least one group, and train keeps one, where there are enough groups.
    """
    ordered = sorted(set(groups))
    count = len(ordered)
    num_val = int(round(val_fraction * count))
    if 0.0 < val_fraction < 1.0 and count >= 2:
        num_val = min(max(num_val, 1), count - 1)
    num_test = int(round(test_fraction * count))
    if 0.0 < test_fraction < 1.0 and count - num_val >= 2:
        num_test = min(max(num_test, 1), count - num_val - 1)
    num_test = min(num_test, count - num_val)
    order = np.random.default_rng(seed).permutation(count).tolist()
    val = {ordered[i] for i in order[:num_val]}
    test = {ordered[i] for i in order[num_val:num_val + num_test]}
    return {g: Split.VAL if g in val else Split.TEST if g in test else Split.TRAIN
            for g in ordered}


def file_windows(record: CommonRoadFile, config: CommonRoadConfig) -> list[Scenario]:
    """Cut one file's forecasting windows.

    Args:
        record: The file, as read by :func:`read_commonroad_file`.
        config: Window lengths, stride and lane radius.

    Returns:
        Scenarios ordered by focal obstacle id, then start step. Ids are
        ``<file stem>/<obstacle id>/<start step>``.

    Raises:
        EmptyInputError: No obstacle of the file has a focal type.
    """
    focal_types = set(config.focal_types)
    candidates = [i for i, kind in enumerate(record.object_types) if kind in focal_types]
    if not candidates:
        raise EmptyInputError(f"{record.path}: no usable vehicles: {len(record.object_types)} "
                              f"dynamic obstacle(s) of types {sorted(set(record.object_types))}, "
                              f"expected at least one of {sorted(focal_types)}")
    m, w = config.history_steps, config.window_steps
    group = file_group(record.path)
    sample_rate_hz = round(1.0 / record.dt_s, 6)
    out = []
    for focal in candidates:
        for start in window_starts(record.valid[focal], w, config.stride_steps).tolist():
            others = np.flatnonzero(record.valid[:, start:start + m].any(axis=1))
            rows = np.concatenate([[focal], others[others != focal]])
            window = slice(start, start + w)
            obstacle_id = int(record.obstacle_ids[focal])
            start_step = record.first_step + int(round(start * record.file_steps_per_step))
            out.append(Scenario(
                scenario_id=f"{record.path.stem}/{obstacle_id}/{start_step}",
                dataset="commonroad",
                source_file=str(record.path.resolve()),
                source_ids={"file": record.path.name, "obstacle_id": obstacle_id,
                            "start_step": start_step, "group": group,
                            "benchmark_id": record.benchmark_id,
                            "commonroad_version": record.version},
                sample_rate_hz=sample_rate_hz,
                history_steps=m,
                future_steps=config.future_steps,
                track_ids=[str(i) for i in record.obstacle_ids[rows].tolist()],
                object_types=[record.object_types[r] for r in rows.tolist()],
                xy_m=record.xy_m[rows, window],
                heading_rad=record.heading_rad[rows, window],
                velocity_mps=record.velocity_mps[rows, window],
                valid=record.valid[rows, window],
                focal_index=0,
                lanes=record.lanes.crop(record.xy_m[focal, start + m - 1], config.lane_radius_m),
            ))
    return out


def longest_run_steps(record: CommonRoadFile, object_types: Iterable[str]) -> int:
    """Most consecutive valid steps of any obstacle of the given types (0 if none)."""
    wanted = set(object_types)
    rows = [i for i, kind in enumerate(record.object_types) if kind in wanted]
    if not rows:
        return 0
    mask = np.pad(record.valid[rows].astype(np.int8), ((0, 0), (1, 1)))
    edges = np.diff(mask, axis=1)
    _, begin = np.nonzero(edges == 1)
    _, end = np.nonzero(edges == -1)
    # Runs alternate begin/end within each row, and nonzero() walks rows in order.
    return int(np.max(end - begin, initial=0))


# ----------------------------------------------------------------------------- the adapter


@dataclass
class ImportStats:
    """Counts of an import so far (filled while :meth:`CommonRoadAdapter.scenarios` runs).

    Attributes:
        files: Files converted.
        windows: Scenarios yielded.
        obstacles: Dynamic obstacles read.
        focal_vehicles: Distinct (file, obstacle) pairs that are focal in at least one window.
        files_without_windows: Files whose vehicles were all shorter than a window.
        library_warnings: Warnings commonroad-io emitted while reading (logged, not printed).
        library_files: Files that gave at least one of them.
        library_first: The first such message.
    """

    files: int = 0
    windows: int = 0
    obstacles: int = 0
    focal_vehicles: int = 0
    files_without_windows: list[str] = field(default_factory=list)
    library_warnings: int = 0
    library_files: int = 0
    library_first: str = ""


def discover_files(inputs: Sequence[Path]) -> list[Path]:
    """The ``.xml`` files named by ``inputs`` (files, or directories searched non-recursively).

    Returns:
        Files sorted by name (then path), so the order does not depend on how they were named.

    Raises:
        EmptyInputError: No ``.xml`` file was found.
        InputFormatError: An input does not exist.
        DuplicateIdError: Two files share a stem (scenario ids would collide).
    """
    files: list[Path] = []
    for item in inputs:
        if item.is_dir():
            files.extend(p for p in item.glob("*.xml") if p.is_file())
        elif item.is_file():
            files.append(item)
        else:
            raise InputFormatError(f"{item}: no such file or directory, expected CommonRoad "
                                   "XML files or a directory of them")
    if not files:
        raise EmptyInputError(f"{', '.join(map(str, inputs)) or '<no inputs>'}: no .xml files, "
                              "expected CommonRoad XML scenario files")
    files = sorted(set(files), key=lambda p: (p.name, str(p)))
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise DuplicateIdError(f"{p}: file stem {p.stem} repeats {stems[p.stem]}, expected "
                                   "unique stems (they prefix the scenario ids)")
        stems[p.stem] = p
    return files


class CommonRoadAdapter(SourceAdapter):
    """CommonRoad XML files (2018b, 2020a) -> forecasting windows, one split of file groups.

    Attributes:
        cfg: The import settings.
        inputs: The files and directories given, as given.
        workers: Processes reading files in parallel (joblib); the output does not depend on it.
        stats: Counts of the import, filled while :meth:`scenarios` runs.
    """

    name = "commonroad"

    def __init__(self, inputs: Sequence[Path], config: CommonRoadConfig | None = None,
                 workers: int = 1) -> None:
        """Find the input files and assign their groups to splits.

        Args:
            inputs: Files and/or directories holding ``.xml`` files.
            config: Settings; the defaults where None.
            workers: Parallel processes, >= 1.

        Raises:
            ConfigError: ``workers`` < 1.
            EmptyInputError: No file, or none in the chosen split.
        """
        if workers < 1:
            raise ConfigError(f"commonroad import: workers={workers}, expected an int >= 1")
        self.cfg = config or CommonRoadConfig()
        self.workers = workers
        self.inputs = [Path(p) for p in inputs]
        self.stats = ImportStats()
        self.all_files = discover_files(inputs)
        #: Components of files kept in one split (``grouping`` vehicles and a split chosen).
        self.components: list[Component] = []
        #: The draw kept (``grouping`` vehicles and a split chosen), else None.
        self.group_split: GroupSplit | None = None
        if self.cfg.grouping is Grouping.NAME or self.cfg.split is Split.ALL:
            self.groups = assign_groups((file_group(p) for p in self.all_files),
                                        self.cfg.val_fraction, self.cfg.split_seed,
                                        self.cfg.test_fraction)
        else:
            analysis = analyse_files(
                self.all_files, time_step_s=self.cfg.time_step_s,
                sample_rate_hz=self.cfg.sample_rate_hz, focal_types=self.cfg.focal_types,
                window_steps=self.cfg.window_steps, stride_steps=self.cfg.stride_steps,
                history_steps=self.cfg.history_steps, overlap=self.cfg.overlap,
                workers=workers)
            self.group_split = file_groups(
                self.all_files, analysis, self.cfg.val_fraction, self.cfg.test_fraction,
                self.cfg.split_seed, by_name=self.cfg.grouping is Grouping.NAME_AND_VEHICLES,
                draws=self.cfg.split_draws)
            self.components = self.group_split.components
            self.groups = {f: c.split for c in self.components for f in c.files}
        key = (lambda p: p.name) if self.components else file_group
        self._files = [p for p in self.all_files if self.cfg.split is Split.ALL
                       or self.groups[key(p)] is self.cfg.split]
        if not self._files:
            raise EmptyInputError(f"{len(self.all_files)} CommonRoad file(s) in "
                                  f"{len(self.groups)} group(s), none in split "
                                  f"{self.cfg.split.value} (val_fraction="
                                  f"{self.cfg.val_fraction}, test_fraction="
                                  f"{self.cfg.test_fraction}), expected at least one")

    def input_files(self) -> list[Path]:
        """The files of the chosen split, sorted by name."""
        return list(self._files)

    def input_paths(self) -> dict[str, Path]:
        """The files and directories given."""
        return {f"input {i + 1}": path for i, path in enumerate(self.inputs)}

    def config(self) -> dict[str, Any]:
        """Every setting that changes the output, including the group assignment."""
        cfg = self.cfg
        return {
            "history_steps": cfg.history_steps,
            "future_steps": cfg.future_steps,
            "extra_steps": cfg.extra_steps,
            "stride_steps": cfg.stride_steps,
            "lane_radius_m": cfg.lane_radius_m,
            "focal_types": list(cfg.focal_types),
            "split": cfg.split.value,
            "val_fraction": cfg.val_fraction,
            "split_seed": cfg.split_seed,
            # name groups, or with shared vehicles the file names of each split
            "val_groups": sorted(g for g, s in self.groups.items() if s is Split.VAL),
            "train_groups": sorted(g for g, s in self.groups.items() if s is Split.TRAIN),
            # only with a test split, so sets made before it existed stay up to date
            **({"test_fraction": cfg.test_fraction,
                "test_groups": sorted(g for g, s in self.groups.items() if s is Split.TEST)}
               if cfg.test_fraction > 0 else {}),
            # shared vehicles join groups since 2026-12-23: the components and what joined them
            **({"grouping": cfg.grouping.value,
                "components": [c.to_json() for c in self.components if len(c.files) > 1],
                # the balanced draw since 2026-12-24
                **({"split_draws": self.group_split.to_json()} if self.group_split else {}),
                "overlap": dataclasses.asdict(cfg.overlap)}
               if self.components else {}),
            # only where set, so sets made before these options existed stay up to date
            **({"time_step_s": cfg.time_step_s} if cfg.time_step_s > 0 else {}),
            **({"sample_rate_hz": cfg.sample_rate_hz} if cfg.sample_rate_hz != 10.0 else {}),
        }

    def _records(self) -> Iterator[CommonRoadFile]:
        read = functools.partial(read_commonroad_file, time_step_s=self.cfg.time_step_s,
                                 sample_rate_hz=self.cfg.sample_rate_hz)
        if self.workers == 1 or len(self._files) == 1:
            yield from map(read, self._files)
            return
        from joblib import Parallel, delayed

        # Workers only read (the library's parsing is most of the time) and send back the
        # step arrays; windows repeat each agent many times and cost more to pickle than to cut.
        # Results come back in input order, so the shards equal those of a serial run.
        parallel = Parallel(n_jobs=min(self.workers, len(self._files)), return_as="generator")
        yield from parallel(delayed(read)(path) for path in self._files)

    def scenarios(self) -> Iterator[Scenario]:
        """Yield every window of the chosen split, files in name order.

        Raises:
            InputFormatError: Any of its subclasses on the first bad file.
            TrackTooShortError: No file gave a window.
        """
        self.stats = stats = ImportStats()
        longest = 0
        for record in self._records():
            scenarios = file_windows(record, self.cfg)
            stats.files += 1
            stats.obstacles += len(record.object_types)
            stats.windows += len(scenarios)
            stats.focal_vehicles += len({sc.focal_track_id for sc in scenarios})
            if record.library_messages:
                stats.library_warnings += len(record.library_messages)
                stats.library_files += 1
                stats.library_first = stats.library_first or record.library_messages[0]
            longest = max(longest, longest_run_steps(record, self.cfg.focal_types))
            if not scenarios:
                stats.files_without_windows.append(record.path.name)
            yield from scenarios
        if stats.windows == 0:
            raise TrackTooShortError(f"{stats.files} CommonRoad file(s) gave no window: the "
                                     f"longest vehicle track has {longest} consecutive steps, "
                                     f"expected at least {self.cfg.window_steps} (history "
                                     f"{self.cfg.history_steps} + future {self.cfg.future_steps}"
                                     f" + extra {self.cfg.extra_steps})")
        if stats.files_without_windows:
            logger.info("commonroad: %d of %d file(s) gave no window (tracks shorter than %d "
                        "steps)", len(stats.files_without_windows), stats.files,
                        self.cfg.window_steps)
