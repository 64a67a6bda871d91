"""The ablation config: one file (``pipelines/ablations/*.yaml``) describes the whole study."""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teachers.config import build_dataclass, load_config_file, set_dotted
from teachers.errors import ConfigError

#: Issue targets of the verdict: relative improvements, except ``brier_margin_max`` (metres).
DEFAULT_TARGETS: dict[str, float] = {
    "misc_min_fde_6": 0.15, "misc_min_fde_1": 0.10, "inconsistency_s1": 0.30,
    "ensemble_min_fde_6": 0.05, "student_vs_best_member": 0.03, "brier_margin_max": 0.25,
    "student_vs_ensemble_max": 0.03}
#: Splits an outside row may give forecasts of.
OUTSIDE_SPLITS = ("train", "val", "test")
#: Matching strategies and similarities of Table 4, in the paper's order.
MATCHINGS = ("forward", "backward", "bidirectional", "hungarian")
SIMILARITIES = ("ade", "fde")


@dataclass(frozen=True)
class DataSpec:
    """Where the scenario shards come from.

    Attributes:
        commonroad: CommonRoad XML directory (imported into ``WORKDIR/data/{train,val}-full``);
            ignored when ``train`` and ``val`` are given.
        train: Ready training shard set (instead of importing).
        val: Ready validation shard set (instead of importing).
        test: Ready held-out test shard set ("" for none, unless imported).
        workers: Processes of the CommonRoad import.
        val_fraction: Fraction of recording groups imported as the val split.
        test_fraction: Fraction of recording groups imported as the held-out test split
            (0: no test split; the tables are then on val, where the choices were made).
        split_seed: Seed of the group permutation of the import.
        train_scenarios: Evenly spaced subset of the training windows (0: all).
        val_scenarios: Evenly spaced subset of the validation windows (0: all).
        test_scenarios: Evenly spaced subset of the test windows (0: all).
    """

    commonroad: str = ""
    train: str = ""
    val: str = ""
    test: str = ""
    workers: int = 2
    val_fraction: float = 0.2
    test_fraction: float = 0.0
    split_seed: int = 0
    train_scenarios: int = 0
    val_scenarios: int = 0
    test_scenarios: int = 0

    def __post_init__(self) -> None:
        if min(self.train_scenarios, self.val_scenarios, self.test_scenarios) < 0 or \
                self.workers < 1:
            raise ConfigError("data: train_scenarios, val_scenarios and test_scenarios must "
                              "be >= 0, workers >= 1")
        if not 0 < self.val_fraction < 1 or not 0 <= self.test_fraction < 1 - self.val_fraction:
            raise ConfigError(f"data: val_fraction={self.val_fraction}, test_fraction="
                              f"{self.test_fraction}: expected 0 < val, 0 <= test, val + test "
                              "< 1")

    @property
    def has_test(self) -> bool:
        """Whether the study has a held-out test split."""
        return bool(self.test) if (self.train and self.val) else self.test_fraction > 0


@dataclass(frozen=True)
class EnsembleSpec:
    """The self-ensemble (teacher) of the TTC rows and of the N study.

    Attributes:
        seeds: Seeds of the member grid (outer loop).
        lrs: Learning rates of the member grid (inner loop).
        members: Members trained: the first ``members`` of the grid.
        overrides: Dotted config overrides applied to every member over the base config.
    """

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    lrs: tuple[float, ...] = (2e-3, 1e-3)
    members: int = 10
    overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.members <= len(self.seeds) * len(self.lrs):
            raise ConfigError(f"ensemble.members={self.members}: expected 1 .. "
                              f"{len(self.seeds) * len(self.lrs)} (seeds x lrs)")


#: Members per batched job under ``batch_seeds`` (2026-12-25, NGSIM, the study's members, 2
#: busy cores: ten of them in one batch took 143 s an epoch, 14 s a member; two batches of
#: five side by side about 52 s an epoch each, 10 s a member).
MEMBER_BATCH = 5


@dataclass(frozen=True)
class AblationConfig:
    """One ablation study.

    Attributes:
        name: Title of the report.
        workdir: Where data, members, targets and runs go (``--workdir`` overrides it).
        report: Markdown report path.
        figure: Fig. 4 PNG path.
        data: Scenario shards.
        base: Nested TrainConfig values shared by every run (paths are filled in here).
        seeds: Seeds of every row of Tables 3, 4 and the J study (Table 5 uses the first).
        headline_seeds: Further seeds of the headline rows (baseline, + refinement, TTC
            alone, full MISC and + spatial, the teacher-free twin of full MISC; + refinement
            is the twin of TTC alone and of the J rows), so their verdicts rest on
            ``len(seeds) + len(headline_seeds)`` seeds.
        other_backbone: Backbone of Table 5 (the base's backbone is the main one); "" leaves
            Table 5 out.
        ensemble: The teacher ensemble.
        teacher_numbers: J of the teacher-number study; its largest is the J of every TTC row.
        ttc_overrides: Dotted TrainConfig values set on every row with teacher targets (the
            TTC rows and the J study) on top of ``base`` and the row's own overrides, such as
            ``loss.teacher_weight``; rows without targets never see them.
        member_numbers: N of the ensemble-size study (each <= ``ensemble.members``).
        member_draws: Draws of N members per N < ``ensemble.members`` (members rotated by
            ``members // draws`` per draw), for the spread of the N study.
        matchings: Matching strategies of Table 4.
        similarities: Similarities of Table 4.
        max_shift: Fig. 4 shifts s = 1 .. max_shift (each <= the data's extra steps).
        inconsistency_scenarios: Scenarios of the report split in the inconsistency curve
            (0: all).
        cluster_restarts: k-means restarts of the cluster stage.
        targets: Issue targets checked in the report's verdict (relative improvements).
        notes: Lines printed verbatim in the report's "Choices made before this run" section:
            what was tried on val before the study (with its numbers and command), so the
            report says why the config is what it is.
        outside_rows: Forecasts made by another model, shown as rows beside the study's own:
            row label -> split (``train``, ``val``, ``test``) -> prediction shard sets (the
            ``teachers predictions`` format, one member directory each), one per seed, in the
            same seed order in every split. Each set must hold exactly the split's scenario
            ids. Evaluated like the runs (:func:`~teachers.ablate.jobs.split_metrics`); the
            report-split entry puts the row into Table 3, ``val`` into the diagnosis, ``train``
            into the fit check. Empty: none (the study renders as without the field).
        fit_check_scenarios: Train windows of the fit check (0: no fit check): each
            diagnosis row's models (their ``best.pt``, nothing retrained), the trivial
            baselines and the outside rows with a ``train`` entry are evaluated on this many
            evenly spaced train windows and on val, to show under- or over-fitting.
        batch_seeds: Train the ensemble's members in batched jobs of at most
            :data:`MEMBER_BATCH` and the seeds of each table row as one
            batch (:mod:`teachers.ensemble.batched`, one job per row; runs that
            cannot batch, and rows of one seed, train as separate jobs): less core time per
            run (``bench/bench_ensemble_train.py``), but a batched run's weights are not
            bit-equal to a separately trained run's, so a study's numbers depend on this
            switch. A run already trained (or started) one way is kept (or resumed) that way.
    """

    name: str = "ablation"
    workdir: str = "runs/ablate"
    report: str = "docs/RESULTS.md"
    figure: str = "docs/fig4_inconsistency.png"
    data: DataSpec = field(default_factory=DataSpec)
    base: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    headline_seeds: tuple[int, ...] = ()
    other_backbone: str = "tpcn"
    ensemble: EnsembleSpec = field(default_factory=EnsembleSpec)
    teacher_numbers: tuple[int, ...] = (1, 3, 6)
    ttc_overrides: dict[str, Any] = field(default_factory=dict)
    member_numbers: tuple[int, ...] = (1, 3, 5, 10)
    member_draws: int = 3
    matchings: tuple[str, ...] = MATCHINGS
    similarities: tuple[str, ...] = SIMILARITIES
    max_shift: int = 5
    inconsistency_scenarios: int = 0
    cluster_restarts: int = 10
    targets: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_TARGETS))
    notes: tuple[str, ...] = ()
    outside_rows: dict[str, dict[str, tuple[str, ...]]] = field(default_factory=dict)
    fit_check_scenarios: int = 0
    batch_seeds: bool = False

    def __post_init__(self) -> None:
        if not self.data.commonroad and not (self.data.train and self.data.val):
            raise ConfigError("data: give commonroad (a directory to import) or both train "
                              "and val shard sets")
        if not self.seeds:
            raise ConfigError("seeds: need at least one")
        if len(set(self.seeds) | set(self.headline_seeds)) != \
                len(self.seeds) + len(self.headline_seeds):
            raise ConfigError(f"seeds {list(self.seeds)} and headline_seeds "
                              f"{list(self.headline_seeds)}: expected distinct seeds")
        if not self.teacher_numbers or min(self.teacher_numbers) < 1:
            raise ConfigError("teacher_numbers: need J values >= 1")
        if not self.member_numbers or not all(1 <= n <= self.ensemble.members
                                              for n in self.member_numbers):
            raise ConfigError(f"member_numbers {list(self.member_numbers)}: each must be in "
                              f"1 .. ensemble.members={self.ensemble.members}")
        bad = sorted(set(self.matchings) - set(MATCHINGS)) + \
            sorted(set(self.similarities) - set(SIMILARITIES))
        if bad:
            raise ConfigError(f"matchings/similarities: unknown {bad}")
        if self.max_shift < 1:
            raise ConfigError("max_shift must be >= 1")
        if self.member_draws < 1:
            raise ConfigError("member_draws must be >= 1")
        if self.fit_check_scenarios < 0:
            raise ConfigError(f"fit_check_scenarios={self.fit_check_scenarios}: expected >= 0 "
                              "(0: no fit check)")
        object.__setattr__(self, "outside_rows", _outside_rows(self.outside_rows,
                                                               self.data.has_test))

    @property
    def report_split(self) -> str:
        """The split every table is on: ``test`` when there is one, else ``val``."""
        return "test" if self.data.has_test else "val"

    def member_offsets(self, num: int) -> list[int]:
        """Start indices of the draws of ``num`` members (one draw when all are taken)."""
        total = self.ensemble.members
        if num >= total:
            return [0]
        step = max(1, total // self.member_draws)
        return sorted({(k * step) % total for k in range(self.member_draws)})

    def with_ttc_overrides(self, values: dict[str, Any]) -> dict[str, Any]:
        """``values`` (nested TrainConfig values) with ``ttc_overrides`` set, in place."""
        for key, value in self.ttc_overrides.items():
            set_dotted(values, key, value)
        return values

    @property
    def ttc_j(self) -> int:
        """J of every TTC row (the largest of ``teacher_numbers``)."""
        return max(self.teacher_numbers)


def _outside_rows(rows: Any, has_test: bool) -> dict[str, dict[str, tuple[str, ...]]]:
    """``outside_rows`` checked (labels, splits, one set per seed everywhere) as tuples.

    Raises:
        ConfigError: Not a mapping of label -> split -> list of paths, an unknown split (or
            ``test`` without a test split), an empty list, or lists of different lengths.
    """
    if not isinstance(rows, Mapping):
        raise ConfigError(f"outside_rows: expected a mapping of row label -> split -> list of "
                          f"prediction shard sets, got {rows!r}")
    allowed = OUTSIDE_SPLITS if has_test else OUTSIDE_SPLITS[:2]
    out: dict[str, dict[str, tuple[str, ...]]] = {}
    for label, splits in rows.items():
        where = f"outside_rows.{label}"
        if not isinstance(label, str) or not label or not isinstance(splits, Mapping) or \
                not splits:
            raise ConfigError(f"{where}: expected a row label with a mapping of split -> list "
                              f"of prediction shard sets, got {splits!r}")
        bad = sorted(str(s) for s in splits if s not in allowed)
        if bad:
            raise ConfigError(f"{where}: unknown split(s) {bad}; expected some of "
                              f"{list(allowed)}")
        sets = {}
        for split, paths in splits.items():
            if not isinstance(paths, list | tuple) or not paths or \
                    not all(isinstance(p, str) and p for p in paths):
                raise ConfigError(f"{where}.{split}: expected a non-empty list of prediction "
                                  f"shard set paths (one per seed), got {paths!r}")
            sets[split] = tuple(paths)
        if "val" not in sets:
            raise ConfigError(f"{where}: no val entry; every outside row needs its val "
                              "forecasts (the diagnosis and the fit check are on val)")
        counts = {split: len(paths) for split, paths in sets.items()}
        if len(set(counts.values())) != 1:
            raise ConfigError(f"{where}: {counts} prediction sets per split; expected one per "
                              "seed, the same seeds in every split")
        out[label] = sets
    slugs: dict[str, str] = {}
    for label in out:
        other = slugs.setdefault(outside_slug(label), label)
        if other != label:
            raise ConfigError(f"outside_rows: labels {other!r} and {label!r} share the directory "
                              f"name {outside_slug(label)!r}; rename one")
    return out


def outside_slug(label: str) -> str:
    """The directory (and stage) name of an outside row: its label's letters and digits."""
    return re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")[:48] or "row"


def load_ablation_config(path: Path, workdir: Path | None = None,
                         data: Mapping[str, str] | None = None) -> AblationConfig:
    """Read an ablation config file (YAML/TOML/JSON).

    Args:
        path: The file.
        workdir: Override of its ``workdir``.
        data: Overrides of its ``data`` section (e.g. ready ``train``/``val`` shard sets).

    Raises:
        ConfigError: Unknown keys, wrong types or invalid values (base config included).
    """
    values = load_config_file(path)
    if workdir is not None:
        values["workdir"] = str(workdir)
    if data:
        values["data"] = {**values.get("data", {}), **data}
    cfg = build_dataclass(AblationConfig, values)
    cfg = AblationConfig(**{**cfg.__dict__, "targets": {**DEFAULT_TARGETS, **cfg.targets}})
    from teachers.train.config import train_config_from_dict

    train_config_from_dict(copy.deepcopy(cfg.base))  # fail early on a bad base
    if cfg.ttc_overrides:
        try:
            train_config_from_dict(cfg.with_ttc_overrides(copy.deepcopy(cfg.base)))
        except ConfigError as err:
            raise ConfigError(f"{path}: ttc_overrides: {err}") from err
    return cfg
