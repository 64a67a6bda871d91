"""Progress bars for long loops (rich), quiet when ``TEACHERS_NO_PROGRESS`` is set.

:func:`package_log_handlers` routes the package's log to a job's files, bars off meanwhile.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterable, Iterator, Sequence
from typing import TypeVar

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")


def progress_enabled() -> bool:
    """Whether progress bars are drawn (off under ``TEACHERS_NO_PROGRESS=1``)."""
    return os.environ.get("TEACHERS_NO_PROGRESS", "") in ("", "0")


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Yield ``items`` while drawing a progress bar on stderr.

    Args:
        items: What to iterate over.
        description: Label shown left of the bar.
        total: Number of items, where ``items`` has no ``len``.
    """
    if not progress_enabled():
        yield from items
        return
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)


@contextlib.contextmanager
def package_log_handlers(handlers: Sequence[logging.Handler]) -> Iterator[None]:
    """Route the package's logging (at INFO at least) to ``handlers``, progress bars off.

    The package logger's level and ``TEACHERS_NO_PROGRESS`` are restored on exit.
    """
    package_logger = logging.getLogger("teachers")
    saved_level, saved_env = package_logger.level, os.environ.get("TEACHERS_NO_PROGRESS")
    for handler in handlers:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: "
                                               "%(message)s"))
        package_logger.addHandler(handler)
    if package_logger.getEffectiveLevel() > logging.INFO:
        package_logger.setLevel(logging.INFO)
    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    try:
        yield
    finally:
        for handler in handlers:
            package_logger.removeHandler(handler)
        package_logger.setLevel(saved_level)
        if saved_env is None:
            os.environ.pop("TEACHERS_NO_PROGRESS", None)
        else:
            os.environ["TEACHERS_NO_PROGRESS"] = saved_env
