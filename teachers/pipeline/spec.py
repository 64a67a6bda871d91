"""Pipeline files: stages of ``teachers`` commands, vars, sweeps; parsed into :class:`Pipeline`.

A pipeline file::

    name: demo
    workdir: runs/demo            # relative to the current directory; {workdir} in args
    vars: {seed: 0}               # substituted as {seed} in args
    stages:
      - name: sim-train
        run: [data, simulate, --seed, "{seed}", --out, "{workdir}/data/train"]
        inputs: []                # paths whose content the stage depends on
        outputs: ["{workdir}/data/train"]
      - name: "train-{recipe}-s{seed}"      # a sweep: one stage per point
        sweep: {seed: [0, 1], recipe: [a, b]}
        run: [train, --config, "pipelines/{recipe}.yaml", --set, "seed={seed}", ...]
      - sweep: [{split: train}, {split: test}]  # a group: its stages once per point
        stages:
          - {name: "predict-{split}", run: [...]}
          - {name: "cluster-{split}", run: [...], after: ["predict-{split}"]}

A sweep is a mapping of lists (the grid: every combination, the first key outermost) or a
list of mappings (the points themselves). Its values are placeholders like vars (and shadow
them) in every field of the stage, or of every stage of a group; expanded names must be
unique, so a sweep stage's name names its variables. An input or output that substitutes to
the empty string is left out (a point can do without one).

A stage runs after every earlier stage it depends on: one whose outputs hold (or are under, or
contain) one of its inputs, and the stages named in its ``after`` (a stage name, or the name
template of a sweep stage for every stage it expanded into).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teachers.config import load_config_file
from teachers.errors import ConfigError

_PLACEHOLDER = re.compile(r"\{([a-zA-Z_][a-zA-Z0-9_]*)\}")
_STAGE_KEYS = {"name", "run", "inputs", "outputs", "after", "sweep"}
_GROUP_KEYS = {"sweep", "stages"}


@dataclass(frozen=True)
class Stage:
    """One stage of a pipeline.

    Attributes:
        name: Unique name (also the log and record file name).
        run: The ``teachers`` arguments, placeholders substituted.
        inputs: Paths the stage reads.
        outputs: Paths the stage writes.
        after: Names of earlier stages it waits for besides those whose outputs it reads.
        template: The name as written in the file (before a sweep's substitution).
    """

    name: str
    run: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    after: tuple[str, ...] = ()
    template: str = ""


@dataclass(frozen=True)
class Pipeline:
    """A parsed pipeline file.

    Attributes:
        name: Pipeline name.
        workdir: Directory the stages write under.
        stages: Stages in file order (sweeps expanded).
        summary: Paths of result files to print at the end (tables, plots).
    """

    name: str
    workdir: Path
    stages: tuple[Stage, ...]
    summary: tuple[str, ...]


def _substitute(text: str, values: Mapping[str, str], where: str, strict: bool = True) -> str:
    def repl(match: re.Match[str]) -> str:
        key = match.group(1)
        if key not in values and not strict:
            return match.group(0)  # an 'after' entry naming a sweep stage's template
        if key not in values:
            raise ConfigError(f"{where}: unknown placeholder {{{key}}}; known: {sorted(values)}")
        return values[key]

    return _PLACEHOLDER.sub(repl, text)


def sweep_points(sweep: Any, where: str) -> list[dict[str, str]]:
    """The points of a ``sweep``: a grid (mapping of lists) or a list of mappings.

    Raises:
        ConfigError: Neither form, an empty list, or ``workdir`` as a variable.
    """
    if isinstance(sweep, Mapping):
        if not sweep or not all(isinstance(v, list) and v for v in sweep.values()):
            raise ConfigError(f"{where}: a grid sweep maps each variable to a non-empty list")
        keys = list(sweep)
        points = [dict(zip(keys, combo, strict=True))
                  for combo in itertools.product(*(sweep[k] for k in keys))]
    elif isinstance(sweep, list) and sweep and all(isinstance(p, Mapping) for p in sweep):
        points = [dict(p) for p in sweep]
    else:
        raise ConfigError(f"{where}: 'sweep' must be a mapping of lists (a grid) or a "
                          "non-empty list of mappings (the points)")
    out = []
    for point in points:
        if "workdir" in point:
            raise ConfigError(f"{where}: 'workdir' cannot be a sweep variable")
        out.append({str(k): str(v) for k, v in point.items()})
    return out


def _expand(items: Any, values: Mapping[str, str], where: str) -> list[Stage]:
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{where}: needs a non-empty list 'stages'")
    stages: list[Stage] = []
    for i, item in enumerate(items):
        here = f"{where}: stage {i}"
        if not isinstance(item, dict):
            raise ConfigError(f"{here}: expected a mapping")
        points = sweep_points(item["sweep"], here) if "sweep" in item else [{}]
        if "stages" in item:
            bad = sorted(set(item) - _GROUP_KEYS)
            if bad or "sweep" not in item:
                raise ConfigError(f"{here}: a group has 'sweep' and 'stages' only"
                                  + (f"; unknown keys {bad}" if bad else ""))
            for point in points:
                stages += _expand(item["stages"], {**values, **point}, f"{here} (group)")
            continue
        bad = sorted(set(item) - _STAGE_KEYS)
        if bad:
            raise ConfigError(f"{here}: unknown keys {bad}")
        template = str(item.get("name", ""))
        if not template:
            raise ConfigError(f"{here}: stage name missing")
        if not isinstance(item.get("run"), list) or not item["run"]:
            raise ConfigError(f"{here} ({template}): 'run' must be a non-empty list of "
                              "arguments")
        for point in points:
            local = {**values, **point}
            label = f"{here} ({template})"

            def subst(seq: Any, local: Mapping[str, str] = local, label: str = label,
                      keep_empty: bool = False, strict: bool = True) -> tuple[str, ...]:
                out = (_substitute(str(v), local, label, strict) for v in (seq or []))
                return tuple(v for v in out if keep_empty or v)

            stages.append(Stage(_substitute(template, local, label),
                                subst(item["run"], keep_empty=True), subst(item.get("inputs")),
                                subst(item.get("outputs")), subst(item.get("after"), strict=False),
                                template))
    return stages


def _check_names(stages: Sequence[Stage], where: str) -> None:
    seen: set[str] = set()
    templates: set[str] = set()
    for stage in stages:
        if stage.name in seen:
            raise ConfigError(f"{where}: stage name {stage.name!r} duplicated (a sweep "
                              "stage's name must name its variables)")
        for name in stage.after:
            if name not in seen and name not in templates:
                raise ConfigError(f"{where}: stage {stage.name!r}: 'after' names {name!r}, "
                                  "which is not an earlier stage")
        seen.add(stage.name)
        templates.add(stage.template)


def load_pipeline(path: Path, workdir: Path | None = None,
                  overrides: dict[str, str] | None = None) -> Pipeline:
    """Parse and check a pipeline file, expanding its sweeps.

    Args:
        path: The YAML file.
        workdir: Override of its ``workdir``.
        overrides: Override of its ``vars``.

    Raises:
        ConfigError: Unknown keys, missing fields, duplicate stage names, unknown placeholders,
            malformed sweeps, ``after`` naming no earlier stage.
    """
    raw = load_config_file(path)
    unknown = sorted(set(raw) - {"name", "workdir", "vars", "stages", "summary"})
    if unknown:
        raise ConfigError(f"{path}: unknown keys {unknown}")
    if not isinstance(raw.get("stages"), list) or not raw["stages"]:
        raise ConfigError(f"{path}: needs a non-empty list 'stages'")
    values = {k: str(v) for k, v in (raw.get("vars") or {}).items()}
    values.update(overrides or {})
    wd = workdir or Path(str(raw.get("workdir", f"runs/{path.stem}")))
    values["workdir"] = str(wd)
    stages = _expand(raw["stages"], values, str(path))
    _check_names(stages, str(path))
    summary = tuple(_substitute(str(v), values, f"{path}: summary")
                    for v in raw.get("summary") or [])
    return Pipeline(str(raw.get("name", path.stem)), wd, tuple(stages), summary)


def _overlaps(a: str, b: str) -> bool:
    import os

    a, b = os.path.abspath(a), os.path.abspath(b)
    return a == b or a.startswith(b.rstrip(os.sep) + os.sep) or \
        b.startswith(a.rstrip(os.sep) + os.sep)


def dependencies(stages: Sequence[Stage]) -> dict[str, set[str]]:
    """Stage name -> names of the earlier stages it waits for (see the module docstring)."""
    deps: dict[str, set[str]] = {}
    for i, stage in enumerate(stages):
        wanted = set(stage.after)
        deps[stage.name] = {
            earlier.name for earlier in stages[:i]
            if earlier.name in wanted or earlier.template in wanted
            or any(_overlaps(p, q) for p in stage.inputs for q in earlier.outputs)}
    return deps
