"""Options of the data commands, their defaults and bounds read from the window config.

:func:`window_options` adds the :class:`~teachers.data.sources.base.WindowConfig` options to a
command (``teachers data import commonroad``, ``teachers data simulate``) and hands it one
``window: WindowConfig``; :func:`lane_radius_option` is the lane-radius option alone, for the
imports whose windows the dataset fixes (Argoverse).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import click

from teachers.data.sources.base import Bound, WindowConfig

_WINDOW_FIELDS = {spec.name: spec for spec in dataclasses.fields(WindowConfig)}

#: Option name, then help, per integer window field (defaults and bounds: the dataclass's).
_WINDOW_HELP: dict[str, tuple[str, str]] = {
    "history_steps": ("--history-steps", "M, observed steps per window."),
    "future_steps": ("--future-steps", "T, steps to predict."),
    "extra_steps": ("--extra-steps", "Steps after M + T (ground truth for windows shifted by "
                                     "s <= this)."),
    "stride_steps": ("--stride", "Steps between window starts of one vehicle."),
}
_LANE_RADIUS_HELP = ("Keep lanes within this distance of the focal agent's last observed "
                     "position, metres.")


def _click_range(bound: Bound, integer: bool) -> click.ParamType:
    if integer:
        return click.IntRange(min=int(bound.low), max=None if bound.high is None
                              else int(bound.high), min_open=bound.low_open)
    return click.FloatRange(min=bound.low, max=bound.high, min_open=bound.low_open)


def lane_radius_option(default_m: float) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--lane-radius-m`` (older spelling ``--lane-radius``), bounded as in WindowConfig.

    Args:
        default_m: The command's default radius, metres.

    Returns:
        A click option decorator; the value arrives as ``lane_radius_m``.
    """
    bound: Bound = _WINDOW_FIELDS["lane_radius_m"].metadata["bound"]
    return click.option("--lane-radius-m", "--lane-radius", "lane_radius_m",
                        type=_click_range(bound, integer=False), default=default_m,
                        show_default=True, help=_LANE_RADIUS_HELP)


def window_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the window options to a click command and pass them as ``window: WindowConfig``.

    ``--history-steps``, ``--future-steps``, ``--extra-steps``, ``--stride`` and
    ``--lane-radius-m``; each default is the dataclass field's default and each range its
    :class:`~teachers.data.sources.base.Bound`, so a value click accepts is one WindowConfig
    accepts.

    Args:
        command: The command function; it takes a ``window`` keyword instead of the five.

    Returns:
        The decorated function.
    """
    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        window = WindowConfig(**{name: kwargs.pop(name) for name in _WINDOW_FIELDS})
        return command(*args, window=window, **kwargs)

    decorated: Callable[..., Any] = lane_radius_option(WindowConfig.lane_radius_m)(run)
    for name, (flag, help_text) in reversed(_WINDOW_HELP.items()):
        spec = _WINDOW_FIELDS[name]
        decorated = click.option(flag, name, type=_click_range(spec.metadata["bound"], True),
                                 default=spec.default, show_default=True,
                                 help=help_text)(decorated)
    return decorated
