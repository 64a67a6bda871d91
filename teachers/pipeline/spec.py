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
unique, so a sweep stage's name names its variables. A sweep value may itself hold
placeholders of the values around the sweep (``{workdir}``, vars, an outer group's variables,
not its own sweep's): ``sweep: [{out: "{workdir}/a"}]`` gives ``{out}`` the path under the
workdir (an unknown one is an error, as anywhere). An input or output that substitutes to
the empty string is left out (a point can do without one).

A stage runs after every earlier stage it depends on: one whose outputs hold (or are under, or
contain) one of its inputs, and the stages named in its ``after`` (a stage name, or the name
template of a sweep stage for every stage it expanded into).

Checks, each a :class:`~teachers.errors.ConfigError` naming the file and the stage: a stage name
(after substitution, so also every name a sweep or ``--var`` makes) names its log and record
files, so it must be a plain file name (:func:`check_stage_name`); ``inputs``, ``outputs``,
``after`` and ``summary`` are lists (a YAML string would be read character by character), ``vars``
a mapping; the sweeps may make at most :data:`MAX_STAGES` stages, counted before anything is
expanded.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teachers.config import load_config_file
from teachers.errors import ConfigError

_PLACEHOLDER = re.compile(r"\{([a-zA-Z_][a-zA-Z0-9_]*)\}")
_STAGE_KEYS = {"name", "run", "inputs", "outputs", "after", "sweep"}
_GROUP_KEYS = {"sweep", "stages"}
#: Keys of a stage holding a list of strings, and what the strings are (for messages).
_LIST_KEYS = {"run": "arguments", "inputs": "paths", "outputs": "paths", "after": "stage names"}
#: A stage name: a plain file name, as it names ``logs/<name>.log`` and ``.pipeline/<name>.json``.
_STAGE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
#: Longest stage name (the record file adds ``.json``; file systems allow 255 bytes).
MAX_NAME_LENGTH = 200
#: Most stages a pipeline may expand into (a larger sweep is almost surely a mistake).
MAX_STAGES = 10_000


@dataclass(frozen=True)
class Stage:
    """One stage of a pipeline.

    Attributes:
        name: Unique name (also the log and record file name, so a plain file name: see
            :func:`check_stage_name`).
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


def check_stage_name(name: str, where: str) -> None:
    """Refuse a stage name that is not a plain file name.

    The name becomes ``logs/<name>.log`` and ``.pipeline/<name>.json`` under the workdir, so it
    is letters, digits, ``.``, ``_`` and ``-``, starting with a letter or digit (no separator,
    no ``..``, no NUL, no hidden file), at most :data:`MAX_NAME_LENGTH` characters.

    Args:
        name: The stage name (after substitution).
        where: The pipeline file and stage, for the message.

    Raises:
        ConfigError: The name is not a plain file name.
    """
    if len(name) <= MAX_NAME_LENGTH and _STAGE_NAME.fullmatch(name) and ".." not in name:
        return
    shown = name if len(name) <= 60 else f"{name[:60]}... ({len(name)} characters)"
    raise ConfigError(f"{where}: stage name {shown!r} is not a plain file name (it names the "
                      "stage's log and record files): expected letters, digits, '.', '_' and "
                      "'-', starting with a letter or digit, no '..', at most "
                      f"{MAX_NAME_LENGTH} characters")


def _check_list(item: Mapping[str, Any], key: str, where: str) -> None:
    """Refuse a stage field that is neither absent/empty nor a list of scalars."""
    value = item.get(key)
    if value is None:
        return
    what = _LIST_KEYS[key]
    if not isinstance(value, list):
        shown = repr(value) if len(repr(value)) <= 60 else f"{repr(value)[:60]}..."
        raise ConfigError(f"{where}: {key!r} must be a list of {what}, got "
                          f"{type(value).__name__} {shown}")
    for entry in value:
        if isinstance(entry, (list, dict)):
            raise ConfigError(f"{where}: {key!r} must be a list of {what}, got an entry "
                              f"that is a {type(entry).__name__}: {entry!r}")


def _sweep_size(sweep: Any) -> int:
    """Points of a well-formed sweep, without making them (1 where malformed: see sweep_points)."""
    if isinstance(sweep, Mapping) and sweep and all(isinstance(v, list) for v in sweep.values()):
        return math.prod(len(v) for v in sweep.values())
    if isinstance(sweep, list) and sweep:
        return len(sweep)
    return 1


def _count_stages(items: Any) -> int:
    """Stages ``items`` expands into, from the sweeps' sizes alone (malformed items count 1)."""
    if not isinstance(items, list):
        return 1
    total = 0
    for item in items:
        points = _sweep_size(item.get("sweep")) if isinstance(item, dict) else 1
        inner = _count_stages(item["stages"]) if isinstance(item, dict) and "stages" in item \
            else 1
        total += points * inner
    return total


def _check_size(items: list[Any], where: str) -> None:
    """Refuse a pipeline whose sweeps would make more than :data:`MAX_STAGES` stages."""
    counts = [_count_stages([item]) for item in items]
    total = sum(counts)
    if total <= MAX_STAGES:
        return
    i = max(range(len(counts)), key=counts.__getitem__)
    item = items[i]
    label = f"{item.get('name')!r}" if isinstance(item, dict) and "name" in item else "a group"
    sweep = item.get("sweep") if isinstance(item, dict) else None
    grid = (" (" + " x ".join(str(len(v)) for v in sweep.values()) + " grid)"
            if isinstance(sweep, Mapping) and len(sweep) > 1 else "")
    raise ConfigError(f"{where}: the sweeps would make {total:,} stages, more than the "
                      f"{MAX_STAGES:,} a pipeline may have; stage {i} ({label}) alone makes "
                      f"{counts[i]:,}{grid}")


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
        # A sweep value may use the values around it ({workdir}, vars, an outer group's
        # variables): substituted here, since a placeholder's value is not scanned again.
        points = ([{k: _substitute(v, values, f"{here}: sweep value {k}={v!r}")
                    for k, v in point.items()} for point in sweep_points(item["sweep"], here)]
                  if "sweep" in item else [{}])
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
        for key in _LIST_KEYS:
            _check_list(item, key, f"{here} ({template})")
        for point in points:
            local = {**values, **point}
            label = f"{here} ({template})"
            name = _substitute(template, local, label)
            check_stage_name(name, label)

            def subst(seq: Any, local: Mapping[str, str] = local, label: str = label,
                      keep_empty: bool = False, strict: bool = True) -> tuple[str, ...]:
                out = (_substitute(str(v), local, label, strict) for v in (seq or []))
                return tuple(v for v in out if keep_empty or v)

            stages.append(Stage(name, subst(item["run"], keep_empty=True),
                                subst(item.get("inputs")), subst(item.get("outputs")),
                                subst(item.get("after"), strict=False), template))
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
            malformed sweeps, ``after`` naming no earlier stage, a stage name that is not a
            plain file name, a list field (``inputs``, ``outputs``, ``after``, ``summary``)
            that is not a list, ``vars`` that is not a mapping, more than :data:`MAX_STAGES`
            stages.
    """
    raw = load_config_file(path)
    unknown = sorted(set(raw) - {"name", "workdir", "vars", "stages", "summary"})
    if unknown:
        raise ConfigError(f"{path}: unknown keys {unknown}")
    if not isinstance(raw.get("stages"), list) or not raw["stages"]:
        raise ConfigError(f"{path}: needs a non-empty list 'stages'")
    for key, expected, kind in (("vars", Mapping, "a mapping of names to values"),
                                ("summary", list, "a list of paths")):
        if raw.get(key) is not None and not isinstance(raw[key], expected):
            raise ConfigError(f"{path}: {key!r} must be {kind}, got "
                              f"{type(raw[key]).__name__}")
    _check_size(raw["stages"], str(path))
    values = {k: str(v) for k, v in (raw.get("vars") or {}).items()}
    values.update(overrides or {})
    wd = workdir or Path(str(raw.get("workdir", f"runs/{path.stem}")))
    values["workdir"] = str(wd)
    stages = _expand(raw["stages"], values, str(path))
    _check_names(stages, str(path))
    summary = tuple(_substitute(str(v), values, f"{path}: summary")
                    for v in raw.get("summary") or [])
    return Pipeline(str(raw.get("name", path.stem)), wd, tuple(stages), summary)


def _path_key(path: str) -> str:
    """A path as :func:`os.path.abspath` spells it, every all-separator root spelled ``/``."""
    full = os.path.abspath(path)
    return os.sep if not full.strip(os.sep) else full


def _ancestors(key: str) -> Iterator[str]:
    """``key`` (from :func:`_path_key`), its parent, ..., the root."""
    while True:
        yield key
        parent = os.path.dirname(key)
        parent = os.sep if not parent.strip(os.sep) else parent
        if parent == key:
            return
        key = parent


def dependencies(stages: Sequence[Stage]) -> dict[str, set[str]]:
    """Stage name -> names of the earlier stages it waits for (see the module docstring).

    Linear in the stages (times the paths' depth): earlier stages are indexed by name, by
    template, by each output path and by every directory above an output, so an input finds
    the outputs equal to it or above it (its own ancestors) and those below it (one lookup).
    """
    deps: dict[str, set[str]] = {}
    names: set[str] = set()
    by_template: dict[str, list[str]] = {}
    output_at: dict[str, set[str]] = {}  # output path -> earlier stages writing it
    output_below: dict[str, set[str]] = {}  # directory -> earlier stages writing at or below it
    for stage in stages:
        wanted = set(stage.after)
        found = wanted & names
        for name in wanted:
            found.update(by_template.get(name, ()))
        for path in stage.inputs:
            key = _path_key(path)
            found.update(output_below.get(key, ()))
            for above in _ancestors(key):
                found.update(output_at.get(above, ()))
        deps[stage.name] = found
        names.add(stage.name)
        by_template.setdefault(stage.template, []).append(stage.name)
        for path in stage.outputs:
            key = _path_key(path)
            output_at.setdefault(key, set()).add(stage.name)
            for above in _ancestors(key):
                output_below.setdefault(above, set()).add(stage.name)
    return deps
