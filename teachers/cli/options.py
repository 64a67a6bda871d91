"""Options shared by several commands, and option defaults read from the config dataclasses.

``parallel_options`` (where jobs run) and ``device_option`` are the one definition of those
options; window options live beside the data commands that take them. ``default_of`` reads a
frozen config dataclass's field default, so a command never retypes one.
"""

from __future__ import annotations

import dataclasses
import enum
import re
from collections.abc import Callable
from typing import Any

import click

BACKENDS = ("serial", "loky", "dask", "ray")
_SCHEDULER_RE = re.compile(r"^(tcp|tls|ucx|inproc|ws|wss)://\S+$")
_DEVICE_RE = re.compile(r"^(cpu|cuda|cuda:\d+)$")


def default_of(config: type, name: str) -> Any:
    """The default of field ``name`` of the dataclass ``config`` (an enum as its value).

    Raises:
        KeyError: No such field, or one without a plain default.
    """
    for item in dataclasses.fields(config):
        if item.name == name:
            if item.default is dataclasses.MISSING:
                raise KeyError(f"{config.__name__}.{name} has no plain default")
            value = item.default
            return value.value if isinstance(value, enum.Enum) else value
    raise KeyError(f"{config.__name__} has no field {name!r}")


def _check_jobs(ctx: click.Context, param: click.Parameter, value: int) -> int:
    if value == 0:
        raise click.BadParameter("expected -1 (one per core) or a positive count")
    return value


def _check_scheduler(ctx: click.Context, param: click.Parameter, value: str | None) -> str:
    if value and not _SCHEDULER_RE.match(value):
        raise click.BadParameter(f"{value!r}: expected a scheduler address like "
                                 "tcp://host:8786")
    return value or ""


def _check_device(ctx: click.Context, param: click.Parameter, value: str | None
                  ) -> str | None:
    if value is not None and not _DEVICE_RE.match(value):
        raise click.BadParameter(f"{value!r}: expected cpu, cuda or cuda:N")
    return value


def parallel_options(default_backend: str = "loky") -> Callable[[Any], Any]:
    """``--backend``, ``--jobs`` and ``--scheduler``: where a command's jobs run."""
    def decorate(fn: Any) -> Any:
        fn = click.option("--scheduler", callback=_check_scheduler, metavar="ADDRESS",
                          help="Running Dask scheduler, e.g. tcp://host:8786 (needs --backend "
                               "dask; without it dask starts a local cluster).")(fn)
        fn = click.option("--jobs", type=click.IntRange(min=-1), default=-1,
                          show_default=True, callback=_check_jobs,
                          help="Concurrent jobs for loky, workers of a local Dask cluster "
                               "(-1: one per core).")(fn)
        fn = click.option("--backend", type=click.Choice(BACKENDS), default=default_backend,
                          show_default=True, help="Where jobs run.")(fn)
        return fn
    return decorate


def parallel_config(backend: str, jobs: int, scheduler: str) -> Any:
    """The :class:`~teachers.parallel.ParallelConfig` of :func:`parallel_options`' values."""
    import os

    from teachers.parallel import Backend, ParallelConfig

    if scheduler and backend != "dask":
        raise click.UsageError("--scheduler needs --backend dask")
    if backend == "dask" and not scheduler and jobs == -1:
        jobs = os.cpu_count() or 1  # a local cluster of one worker per core
    return ParallelConfig(Backend(backend), n_jobs=jobs, scheduler=scheduler)


def device_option(default: str | None = "cpu", help_suffix: str = "") -> Callable[[Any], Any]:
    """``--device``: cpu, cuda or cuda:N (``default`` None: leave the config's value)."""
    return click.option("--device", default=default, show_default=default is not None,
                        callback=_check_device, help="cpu, cuda or cuda:N" + help_suffix + ".")


def train_config_options(fn: Any) -> Any:
    """``--config``, ``--set``, ``--train``, ``--val``, ``--epochs``: a training config.

    The command gets ``config_path``, ``overrides``, ``train_shards``, ``val_shards`` and
    ``epochs``; :func:`train_config_fields` turns the typed ones into config fields.
    """
    from pathlib import Path

    fn = click.option("--epochs", type=click.IntRange(min=1), help="Sets optim.epochs.")(fn)
    fn = click.option("--val", "val_shards", help="Validation shard set (sets data.val).")(fn)
    fn = click.option("--train", "train_shards", help="Training shard set (sets data.train).")(fn)
    fn = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                      help="Override a config key, e.g. --set loss.temporal=true "
                           "(repeatable).")(fn)
    fn = click.option("--config", "config_path", type=click.Path(exists=True, dir_okay=False,
                      path_type=Path),
                      help="YAML/TOML training config (defaults where absent).")(fn)
    return fn


def train_config_fields(**options: Any) -> dict[str, Any]:
    """Config fields (``data.train`` ...) of the typed training options that were given."""
    keys = {"train_shards": "data.train", "val_shards": "data.val",
            "target_shards": "data.targets", "epochs": "optim.epochs", "seed": "seed",
            "device": "device"}
    return {keys[name]: value for name, value in options.items() if value is not None}
