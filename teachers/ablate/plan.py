"""The study's plan: recipes (table rows' configs) -> distinct runs, and the report's tables."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teachers.ablate.config import AblationConfig, outside_slug
from teachers.config import set_dotted
from teachers.data.formats.shards import config_hash


@dataclass(frozen=True)
class Recipe:
    """One table row's config: overrides of the base config.

    Attributes:
        key: Unique name (first user's name is the run directory's).
        overrides: Dotted key -> value.
        targets_j: J of the teacher targets the row trains with (0: no TTC).
        headline: Repeated over every seed of the study.
        more_seeds: A headline row of the verdicts: also over the study's
            ``headline_seeds``.
    """

    key: str
    overrides: tuple[tuple[str, Any], ...]
    targets_j: int = 0
    headline: bool = False
    more_seeds: bool = False


@dataclass(frozen=True)
class Row:
    """One row of a report table.

    Attributes:
        label: Row name.
        recipe: Recipe key.
        flags: Extra cells before the metrics (checkmarks, matching, J, ...).
    """

    label: str
    recipe: str
    flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class RunSpec:
    """One training run (a recipe at one seed).

    Attributes:
        run_id: Directory name under ``WORKDIR/runs``.
        recipe: Recipe key that named it (others may share it).
        seed: Seed.
        values: Full nested TrainConfig values.
        targets_j: J of its teacher targets (0: none).
    """

    run_id: str
    recipe: str
    seed: int
    values: dict[str, Any]
    targets_j: int


# The baseline has no goal, so nothing to anchor its completion on (the default, so a
# config without the anchor hashes as before).
_NO_ARCH = (("model.use_goal", False), ("model.use_refinement", False),
            ("model.goal_anchored_completion", False))
_GOAL = (("model.use_goal", True), ("model.use_refinement", False))
_GOAL_REF = (("model.use_goal", True), ("model.use_refinement", True))
_TEMPORAL = (("loss.temporal", True),)
_SPATIAL = (("loss.spatial", True),)
_TTC = (("loss.teacher", True),)
_CHECK = "✓"


def recipes(cfg: AblationConfig) -> dict[str, Recipe]:
    """Every recipe of the study, by key."""
    j = cfg.ttc_j
    out = [
        Recipe("t3-baseline", _NO_ARCH, headline=True, more_seeds=True),
        Recipe("t3-goal", _GOAL, headline=True),
        Recipe("t3-goal-ref", _GOAL_REF, headline=True, more_seeds=True),
        Recipe("t3-temporal", _GOAL_REF + _TEMPORAL, headline=True),
        Recipe("t3-spatial", _GOAL_REF + _TEMPORAL + _SPATIAL, headline=True, more_seeds=True),
        Recipe("t3-ttc", _GOAL_REF + _TTC, targets_j=j, headline=True, more_seeds=True),
        Recipe("t3-misc", _GOAL_REF + _TEMPORAL + _SPATIAL + _TTC, targets_j=j, headline=True,
               more_seeds=True),
    ]
    for matching in cfg.matchings:
        for similarity in cfg.similarities:
            out.append(Recipe(f"t4-{matching}-{similarity}", _GOAL_REF + _TEMPORAL + _SPATIAL
                              + (("loss.matching", matching), ("loss.similarity", similarity)),
                              headline=True))
    for num in cfg.teacher_numbers:
        out.append(Recipe(f"j{num}-ttc", _GOAL_REF + _TTC, targets_j=num, headline=True))
    if not cfg.other_backbone:
        return {r.key: r for r in out}
    other = (("model.backbone", cfg.other_backbone),)
    out += [
        Recipe(f"t5-{cfg.other_backbone}-base", other + _GOAL_REF),
        Recipe(f"t5-{cfg.other_backbone}-consistency", other + _GOAL_REF + _TEMPORAL
               + _SPATIAL),
        Recipe(f"t5-{cfg.other_backbone}-ttc", other + _GOAL_REF + _TTC, targets_j=j),
    ]
    return {r.key: r for r in out}


def recipe_seeds(cfg: AblationConfig, recipe: Recipe) -> tuple[int, ...]:
    """The seeds ``recipe`` runs over.

    All of them for a headline row of the verdicts, the study's seeds for a repeated row,
    else the first.
    """
    if recipe.more_seeds:
        return tuple(cfg.seeds) + tuple(cfg.headline_seeds)
    return tuple(cfg.seeds) if recipe.headline else tuple(cfg.seeds[:1])


def tables(cfg: AblationConfig) -> dict[str, list[Row]]:
    """The report's tables: title -> rows (recipes by key)."""
    c, o = _CHECK, ""
    t3 = [Row("baseline", "t3-baseline", (o, o, o, o, o)),
          Row("+ goal", "t3-goal", (c, o, o, o, o)),
          Row("+ refinement", "t3-goal-ref", (c, c, o, o, o)),
          Row("+ temporal", "t3-temporal", (c, c, c, o, o)),
          Row("+ spatial", "t3-spatial", (c, c, c, c, o)),
          Row("TTC alone", "t3-ttc", (c, c, o, o, c)),
          Row("full MISC", "t3-misc", (c, c, c, c, c))]
    t4 = [Row(m, f"t4-{m}-{s}", (s.upper(),)) for m in cfg.matchings for s in cfg.similarities]
    tj = [Row(f"J={num}", f"j{num}-ttc", (str(num),)) for num in cfg.teacher_numbers]
    bb = cfg.other_backbone
    t5 = [Row(f"{bb}", f"t5-{bb}-base", (bb, "×", "×")),
          Row(f"{bb} + consistency", f"t5-{bb}-consistency", (bb, c, "×")),
          Row(f"{bb} + TTC", f"t5-{bb}-ttc", (bb, "×", c))]
    return {"table3": t3, "table4": t4, "tableJ": tj, "table5": t5 if bb else []}


def data_paths(cfg: AblationConfig, workdir: Path) -> dict[str, Path]:
    """Split -> the (absolute) shard set its models train or are evaluated on."""
    data = cfg.data
    names = ("train", "val", "test") if data.has_test else ("train", "val")
    if data.train and data.val:
        full = {"train": Path(data.train), "val": Path(data.val)}
        if data.test:
            full["test"] = Path(data.test)
    else:
        full = {split: workdir / "data" / f"{split}-full" for split in names}
    limits = {"train": data.train_scenarios, "val": data.val_scenarios,
              "test": data.test_scenarios}
    return {split: (full[split] if not limits[split] else
                    workdir / "data" / f"{split}-{limits[split]}").resolve()
            for split in names}


#: Rows of the val diagnosis, after the trivial baselines and the outside rows: (label,
#: Table 3 recipe).
DIAGNOSIS_RECIPES = (("baseline", "t3-baseline"), ("+ refinement", "t3-goal-ref"),
                     ("+ temporal", "t3-temporal"), ("TTC alone", "t3-ttc"),
                     ("full MISC", "t3-misc"))


def outside_dir(workdir: Path, label: str, index: int) -> Path:
    """Where the result of an outside row's ``index``-th prediction set (seed) goes."""
    return workdir / "outside" / outside_slug(label) / f"s{index}"


def fit_check_dir(workdir: Path) -> Path:
    """The fit check's folder: its train windows, the baselines' and every run's results."""
    return workdir / "fit-check"


def fit_check_train(cfg: AblationConfig, workdir: Path) -> Path:
    """The fit check's train windows: ``fit_check_scenarios`` evenly spaced train windows."""
    return fit_check_dir(workdir) / f"train-{cfg.fit_check_scenarios}"


def fit_check_path(workdir: Path, run_id: str) -> Path:
    """A run's fit-check result (its ``best.pt`` on the fit check's train windows and val)."""
    return fit_check_dir(workdir) / "runs" / f"{run_id}.json"


def diagnosis_run_ids(cfg: AblationConfig, index: dict[tuple[str, int], str]) -> list[str]:
    """The runs of the diagnosis rows (:data:`DIAGNOSIS_RECIPES` over their seeds), once each."""
    recipe_of = recipes(cfg)
    out: list[str] = []
    for _, key in DIAGNOSIS_RECIPES:
        for seed in recipe_seeds(cfg, recipe_of[key]):
            run_id = index.get((key, seed))
            if run_id is not None and run_id not in out:
                out.append(run_id)
    return out


def targets_dir(workdir: Path, split: str, members: int, num_targets: int,
                offset: int = 0) -> Path:
    """Teacher-target shard set of ``members`` members from index ``offset`` at J."""
    draw = f"-o{offset}" if offset else ""
    return workdir / "targets" / f"{split}-N{members}-J{num_targets}{draw}"


def plan_runs(cfg: AblationConfig, workdir: Path, train: Path, val: Path,
              ) -> tuple[list[RunSpec], dict[tuple[str, int], str]]:
    """Every distinct training run, and (recipe, seed) -> run id.

    Recipes whose final configs are equal share one run (the first recipe names it).
    """
    from teachers.train.config import train_config_from_dict

    runs: list[RunSpec] = []
    by_hash: dict[str, str] = {}
    index: dict[tuple[str, int], str] = {}
    for recipe in recipes(cfg).values():
        for seed in recipe_seeds(cfg, recipe):
            values = copy.deepcopy(cfg.base)
            for key, value in recipe.overrides:
                set_dotted(values, key, value)
            set_dotted(values, "seed", seed)
            set_dotted(values, "data.train", str(train))
            set_dotted(values, "data.val", str(val))
            if recipe.targets_j:
                set_dotted(values, "data.targets", str(targets_dir(
                    workdir, "train", cfg.ensemble.members, recipe.targets_j)))
                cfg.with_ttc_overrides(values)
            full = train_config_from_dict(copy.deepcopy(values)).to_dict()
            key = config_hash(full)
            if key not in by_hash:
                by_hash[key] = f"{recipe.key}-s{seed}"
                runs.append(RunSpec(by_hash[key], recipe.key, seed, values, recipe.targets_j))
            index[(recipe.key, seed)] = by_hash[key]
    return runs, index



def run_order(runs: list[RunSpec], cfg: AblationConfig) -> list[RunSpec]:
    """Runs in the order they are started.

    Table 3 at the first seed goes first, then Table 3's other seeds one seed at a time (their
    error bars carry the verdicts; a study cut short has every Table 3 row at the same number
    of seeds), then every other table's rows, also a seed at a time; within each group the
    slowest-looking runs first, for load balance.
    """
    other = cfg.other_backbone
    table3 = {row.recipe for row in tables(cfg)["table3"]}
    seeds = list(cfg.seeds) + [s for s in cfg.headline_seeds if s not in cfg.seeds]

    def group(run: RunSpec) -> tuple[int, int]:
        layer = seeds.index(run.seed) if run.seed in seeds else len(seeds)
        if run.recipe in table3:
            return (0, layer)
        return (1, layer)

    def cost(run: RunSpec) -> float:
        loss = run.values.get("loss", {})
        model = run.values.get("model", {})
        return (4.0 if model.get("backbone") == other else 1.0) * \
            (1.3 if loss.get("temporal") else 1.0) * (1.2 if loss.get("spatial") else 1.0)

    return sorted(runs, key=lambda r: (group(r), -cost(r)))
