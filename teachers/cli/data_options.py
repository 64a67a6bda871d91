"""Options of the data commands, their defaults and bounds read from the window config.

:func:`window_options` adds the :class:`~teachers.data.sources.base.WindowConfig` options to a
command (``teachers data import commonroad``, ``teachers data simulate``), in seconds or in
steps of the source's rate, and hands it one ``window: WindowConfig``;
:func:`lane_radius_option` is the lane-radius option alone, for the imports whose windows the
dataset fixes (Argoverse, Waymo Open Motion); :func:`future_option` is the future alone
(``--future-s``/``--future-steps``, one of the two) for an import whose history the dataset
fixes and whose future may be cut shorter (Waymo Open Motion: 1.1 s + 8 s at 10 Hz).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import click

from teachers.data.sources.base import (
    DEFAULT_FUTURE_S,
    DEFAULT_HISTORY_S,
    DEFAULT_STRIDE_S,
    Bound,
    WindowConfig,
    duration_steps,
    lane_radius_for_future_m,
)
from teachers.errors import ConfigError, WindowDurationError

_WINDOW_FIELDS = {spec.name: spec for spec in dataclasses.fields(WindowConfig)}


@dataclass(frozen=True)
class _WindowOption:
    """One integer window field as two options: seconds and steps (exactly one may be given).

    Attributes:
        field: The WindowConfig field (steps).
        seconds_flag: The option in seconds (``--history-s``).
        steps_flags: The option in steps, with any older spelling (``--stride``).
        what: What the field is, for the help.
        default_s: Default in seconds, converted at the source's rate; None: the field's
            default in steps, whatever the rate.
    """

    field: str
    seconds_flag: str
    steps_flags: tuple[str, ...]
    what: str
    default_s: float | None

    @property
    def seconds_param(self) -> str:
        return self.seconds_flag.lstrip("-").replace("-", "_")

    @property
    def steps_param(self) -> str:
        return f"{self.field}_given"


_WINDOW_OPTIONS = (
    _WindowOption("history_steps", "--history-s", ("--history-steps",),
                  "M, the observed history per window", DEFAULT_HISTORY_S),
    _WindowOption("future_steps", "--future-s", ("--future-steps",),
                  "T, the future to predict", DEFAULT_FUTURE_S),
    _WindowOption("extra_steps", "--extra-s", ("--extra-steps",),
                  "Ground truth after M + T, for windows shifted by s <= this", None),
    _WindowOption("stride_steps", "--stride-s", ("--stride", "--stride-steps"),
                  "Time between window starts of one vehicle", DEFAULT_STRIDE_S),
)
_LANE_RADIUS_HELP = ("Keep lanes within this distance of the focal agent's last observed "
                     "position, metres.")


def _click_range(bound: Bound, integer: bool) -> click.ParamType:
    if integer:
        return click.IntRange(min=int(bound.low), max=None if bound.high is None
                              else int(bound.high), min_open=bound.low_open)
    return click.FloatRange(min=bound.low, max=bound.high, min_open=bound.low_open)


def lane_radius_option(default_m: float | None
                       ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--lane-radius-m`` (older spelling ``--lane-radius``), bounded as in WindowConfig.

    Args:
        default_m: The command's default radius, metres; None: sized to the future horizon
            (:func:`~teachers.data.sources.base.lane_radius_for_future_m`, by
            :func:`window_options`).

    Returns:
        A click option decorator; the value arrives as ``lane_radius_m``.
    """
    bound: Bound = _WINDOW_FIELDS["lane_radius_m"].metadata["bound"]
    sized = (" [default: 80 up to a 3 s future, then 25 m/s x the future + 5 m: 155 at 6 s]"
             if default_m is None else "")
    return click.option("--lane-radius-m", "--lane-radius", "lane_radius_m",
                        type=_click_range(bound, integer=False), default=default_m,
                        show_default=default_m is not None, help=_LANE_RADIUS_HELP + sized)


def _steps_of(option: _WindowOption, seconds: float | None, steps: int | None,
              sample_rate_hz: float) -> int:
    """The field's steps from whichever of its two options was given (or the default).

    Raises:
        click.UsageError: Both options were given.
        click.BadParameter: The seconds are not a whole number of steps at the rate.
    """
    if seconds is not None and steps is not None:
        raise click.UsageError(f"{option.seconds_flag} and {option.steps_flags[0]} both set "
                               f"{option.field}; pass one")
    if steps is not None:
        return steps
    spec = _WINDOW_FIELDS[option.field]
    if seconds is None and option.default_s is None:
        assert isinstance(spec.default, int)
        return spec.default
    given = seconds if seconds is not None else option.default_s
    assert given is not None
    try:
        return duration_steps(given, sample_rate_hz, option.seconds_flag)
    except WindowDurationError as err:
        remedy = "" if seconds is not None else (
            f" (its default; pass {option.seconds_flag} or {option.steps_flags[0]})")
        raise click.BadParameter(f"{err}{remedy}", param_hint=f"'{option.seconds_flag}'"
                                 ) from err


def window_options(sample_rate_hz: float | None = None
                   ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Add the window options to a click command and pass them as ``window: WindowConfig``.

    Each window field is an option in seconds and one in steps of the source's rate
    (``--history-s``/``--history-steps``, ``--future-s``/``--future-steps``,
    ``--extra-s``/``--extra-steps``, ``--stride-s``/``--stride``), of which one may be given
    (both: a usage error); seconds are converted exactly
    (:func:`~teachers.data.sources.base.duration_steps`: 2.05 s at 10 Hz is refused). The
    defaults are 2 s of history, 3 s of future, 5 extra steps and a 1 s stride (the
    dataclass's step defaults at 10 Hz). ``--lane-radius-m`` where given is used as is, else
    sized to the future (:func:`~teachers.data.sources.base.lane_radius_for_future_m`). Step
    ranges are the fields' :class:`~teachers.data.sources.base.Bound`, so a value click
    accepts is one WindowConfig accepts.

    Args:
        sample_rate_hz: The source's fixed rate (SUMO: 10 Hz); None: the command's own
            ``sample_rate_hz`` parameter (``--sample-rate-hz``), which it still receives.

    Returns:
        A decorator; the decorated command takes a ``window`` keyword instead of the options.
    """
    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            rate = kwargs["sample_rate_hz"] if sample_rate_hz is None else sample_rate_hz
            values = {option.field: _steps_of(option, kwargs.pop(option.seconds_param),
                                              kwargs.pop(option.steps_param), float(rate))
                      for option in _WINDOW_OPTIONS}
            radius = kwargs.pop("lane_radius_m")
            if radius is None:
                radius = lane_radius_for_future_m(values["future_steps"] / float(rate))
            try:
                window = WindowConfig(**values, lane_radius_m=radius)
            except ConfigError as err:  # seconds within the options' ranges, too few steps
                raise click.UsageError(f"{err} (at {float(rate):g} Hz)") from err
            return command(*args, window=window, **kwargs)

        decorated: Callable[..., Any] = lane_radius_option(None)(run)
        for option in reversed(_WINDOW_OPTIONS):
            spec = _WINDOW_FIELDS[option.field]
            bound: Bound = spec.metadata["bound"]
            if option.default_s is None:
                default_s, default_steps = "", f" [default: {spec.default}]"
            else:
                default_s, default_steps = f" [default: {option.default_s:g} s]", ""
            decorated = click.option(
                *option.steps_flags, option.steps_param, type=_click_range(bound, True),
                default=None, help=f"The same in steps of the source's rate (instead of "
                f"{option.seconds_flag}).{default_steps}")(decorated)
            decorated = click.option(
                option.seconds_flag, option.seconds_param, default=None,
                type=click.FloatRange(min=0.0, min_open=bound.low > 0 or bound.low_open),
                help=f"{option.what}, seconds: a whole number of steps at the source's "
                f"rate.{default_s}")(decorated)
        return decorated

    return decorate


def future_option(sample_rate_hz: float, default_steps: int, max_steps: int, what: str,
                  ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--future-s`` and ``--future-steps`` of a source with a fixed rate; one may be given.

    The same rules as :func:`window_options`' future (both given: a usage error; seconds
    converted exactly at the rate), for an import whose other window fields the dataset fixes.

    Args:
        sample_rate_hz: The source's rate (Waymo Open Motion: 10 Hz).
        default_steps: T when neither option is given.
        max_steps: The most steps the source has after its history.
        what: What the future is, for the help.

    Returns:
        A decorator; the decorated command takes ``future_steps`` (an int) instead of the
        two options.
    """
    option = _WindowOption("future_steps", "--future-s", ("--future-steps",), what,
                           default_steps / sample_rate_hz)

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            kwargs["future_steps"] = _steps_of(option, kwargs.pop(option.seconds_param),
                                               kwargs.pop(option.steps_param), sample_rate_hz)
            return command(*args, **kwargs)

        decorated: Callable[..., Any] = click.option(
            *option.steps_flags, option.steps_param, type=click.IntRange(min=1, max=max_steps),
            default=None, help=f"The same in steps at {sample_rate_hz:g} Hz (instead of "
            f"{option.seconds_flag}). [default: {default_steps}]")(run)
        return click.option(
            option.seconds_flag, option.seconds_param, default=None,
            type=click.FloatRange(min=0.0, min_open=True, max=max_steps / sample_rate_hz),
            help=f"{what}, seconds: a whole number of steps at {sample_rate_hz:g} Hz. "
            f"[default: {default_steps / sample_rate_hz:g} s]")(decorated)

    return decorate
