"""The one interface every data source adapter implements, the window settings, the driver.

An adapter turns its source (files or a simulator) into
:class:`~teachers.data.formats.scenario.Scenario` objects in a deterministic order; :func:`convert`
hashes its inputs, writes the shard set atomically and resumably, and shows progress. Adapters that
cut windows out of long recordings (CommonRoad, SUMO) take their window settings as
:class:`WindowConfig`, which their configs extend.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from teachers.data.formats.paths import not_utf8, refuse_overlap
from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M, Scenario
from teachers.data.formats.shards import ShardSetSpec, file_sha256, write_scenario_shards
from teachers.errors import ConfigError, InvalidValueError, WindowDurationError
from teachers.progress import track


@dataclass(frozen=True)
class Bound:
    """The accepted range of a numeric setting.

    Attributes:
        low: Smallest value (excluded where ``low_open``).
        high: Largest value, None for no upper bound.
        low_open: Whether ``low`` itself is refused.
    """

    low: float
    high: float | None = None
    low_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in the range (NaN never does)."""
        above = value > self.low if self.low_open else value >= self.low
        return bool(above and (self.high is None or value <= self.high))

    def describe(self) -> str:
        """The range as text: ``>= 2``, ``in (0, 1e+07]``."""
        if self.high is None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"


def _window_field(default: float, bound: Bound) -> Any:
    return field(default=default, metadata={"bound": bound})


#: Default window in seconds, converted at each source's rate: at 10 Hz these are the step
#: defaults of :class:`WindowConfig` (20 + 30 steps, stride 10), so that shards made before
#: windows were given in seconds keep their bytes. ``extra`` stays in steps (5): it serves the
#: shift ``s`` of temporal consistency, which is counted in steps.
DEFAULT_HISTORY_S = 2.0
DEFAULT_FUTURE_S = 3.0
DEFAULT_STRIDE_S = 1.0
#: Lane crop radius at the default 3 s future, metres.
DEFAULT_LANE_RADIUS_M = 80.0
#: Speed the lane crop is sized for, m/s (90 km/h; see :class:`WindowConfig`).
LANE_REACH_SPEED_MPS = 25.0
#: Lane crop beyond the reach, metres (about a lane width and a half: the lane the end point
#: lies on, not only its centre).
LANE_REACH_MARGIN_M = 5.0
#: Tolerance of an exact seconds -> steps conversion, steps.
_STEP_TOLERANCE = 1e-6


def duration_steps(seconds: float, sample_rate_hz: float, name: str) -> int:
    """Steps of a duration at a rate, exactly: ``seconds * rate`` must be a whole number.

    Args:
        seconds: The duration, >= 0.
        sample_rate_hz: Steps per second of the source, > 0.
        name: Names the setting in the message (an option, ``--future-s``).

    Returns:
        ``round(seconds * sample_rate_hz)`` (2 s at 10 Hz -> 20, 3 s at 5 Hz -> 15).

    Raises:
        WindowDurationError: The duration or the rate is not finite and in range, or the
            duration is not a whole number of steps within 1e-6 (2.05 s at 10 Hz).
    """
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise WindowDurationError(f"{name}: sample rate {sample_rate_hz!r} Hz, expected a "
                                  "finite number > 0")
    if not (math.isfinite(seconds) and seconds >= 0):
        raise WindowDurationError(f"{name}={seconds!r} s, expected a finite duration >= 0")
    exact = seconds * sample_rate_hz
    if abs(exact - round(exact)) > _STEP_TOLERANCE:
        raise WindowDurationError(
            f"{name}={seconds:g} s is {exact:.6g} steps at {sample_rate_hz:g} Hz, expected a "
            f"whole number of steps (a multiple of {1.0 / sample_rate_hz:g} s)")
    return int(round(exact))


def lane_radius_for_future_m(future_s: float) -> float:
    """The lane crop radius, metres, for a future of ``future_s`` seconds (see WindowConfig).

    ``max(80, 25 m/s * future_s + 5 m)``: 80 m up to the default 3 s future, then growing at
    :data:`LANE_REACH_SPEED_MPS` (6 s -> 155 m, 8 s -> 205 m).
    """
    return max(DEFAULT_LANE_RADIUS_M, LANE_REACH_SPEED_MPS * future_s + LANE_REACH_MARGIN_M)


@dataclass(frozen=True)
class WindowConfig:
    """How a recording is cut into forecasting windows, and which lanes each window keeps.

    A window is ``W = M + T + extra`` consecutive steps of its focal vehicle; a vehicle's
    windows start ``stride_steps`` apart. Each field's bound is its ``Bound`` in the field
    metadata (``dataclasses.fields(WindowConfig)``), which :meth:`__post_init__` checks and the
    command-line options (:func:`teachers.cli.data_options.window_options`) read.

    The fields are steps of the source's rate. The commands take them in seconds too
    (``--history-s 2 --future-s 3 --stride-s 1`` by default, :data:`DEFAULT_HISTORY_S` ...,
    converted exactly by :func:`duration_steps`: 20 + 30 steps at 10 Hz, 10 + 15 at 5 Hz).
    Where the user gives no lane radius the commands size it to the future horizon
    (:func:`lane_radius_for_future_m`): ``max(80 m, v * T_s + 5 m)`` with ``v`` = 25 m/s
    (90 km/h; the fastest NGSIM focal vehicle covers 67.4 m in its 3 s future, 22.5 m/s, over
    the 9,254 train + val + test windows of the 2026-12-24 study), so a vehicle at a plausible
    speed keeps its ground truth inside the crop; that is 80 m at the default 3 s future (the
    default radius before windows were given in seconds) and 155 m at 6 s. A radius given
    explicitly is used as is, and so is this field's default where a WindowConfig is built in
    code.

    Attributes:
        history_steps: M, observed steps per window, >= 2 (one step shows no motion, and the
            model's features need the last two).
        future_steps: T, steps to predict, >= 1.
        extra_steps: Steps after M + T, so that windows shifted by s <= extra keep their ground
            truth, >= 0.
        stride_steps: Steps between the starts of consecutive windows of one vehicle, >= 1.
        lane_radius_m: Keep lanes that pass this close to the focal vehicle's last observed
            position, metres, in (0, 1e7] (1e7 m bounds every coordinate).
    """

    history_steps: int = _window_field(20, Bound(2))
    future_steps: int = _window_field(30, Bound(1))
    extra_steps: int = _window_field(5, Bound(0))
    stride_steps: int = _window_field(10, Bound(1))
    lane_radius_m: float = _window_field(DEFAULT_LANE_RADIUS_M,
                                         Bound(0.0, MAX_ABS_COORDINATE_M, low_open=True))

    def __post_init__(self) -> None:
        """Check every window field against its bound.

        Raises:
            ConfigError: A field is out of its bound or of the wrong type.
        """
        for spec in fields(WindowConfig):
            value = getattr(self, spec.name)
            bound: Bound = spec.metadata["bound"]
            if isinstance(spec.default, int):
                ok = isinstance(value, int) and not isinstance(value, bool)
                what = "an int"
            else:
                ok = (isinstance(value, int | float) and not isinstance(value, bool)
                      and math.isfinite(value))
                what = "a finite number"
            if not (ok and bound.contains(value)):
                raise ConfigError(f"{type(self).__name__}.{spec.name}={value!r}, expected "
                                  f"{what} {bound.describe()}")

    @property
    def window_steps(self) -> int:
        """W = M + T + extra, the steps of every window."""
        return self.history_steps + self.future_steps + self.extra_steps


def check_lane_radius_m(lane_radius_m: float) -> None:
    """Refuse a lane crop radius that is not a finite number > 0 (metres), as adapters do.

    Raises:
        InvalidValueError: Naming the value.
    """
    if not math.isfinite(lane_radius_m) or lane_radius_m <= 0:
        raise InvalidValueError(f"lane_radius_m={lane_radius_m}, expected a finite number > 0")


class SourceAdapter(abc.ABC):
    """A data source: its input files, its config, and the scenarios it yields."""

    #: Short name, one of :data:`teachers.data.formats.scenario.DATASETS`.
    name: str = ""

    @abc.abstractmethod
    def input_files(self) -> list[Path]:
        """Input files in a deterministic (sorted) order; may be empty for a simulator."""

    @abc.abstractmethod
    def config(self) -> dict[str, Any]:
        """Every setting that changes the output, JSON-serialisable."""

    @abc.abstractmethod
    def scenarios(self) -> Iterator[Scenario]:
        """Yield scenarios in a deterministic order, raising named errors on bad input."""

    def input_paths(self) -> dict[str, Path]:
        """What each input is -> the file or directory given, for the output path check.

        The default names every input file; adapters that read a directory name it instead,
        so that an output inside it is refused too.
        """
        return {f"file {p.name}": p for p in self.input_files()}

    def input_fingerprints(self) -> dict[str, str]:
        """Input name -> sha256; a simulator overrides this with its seed and versions."""
        return {p.name: file_sha256(p) for p in self.input_files()}

    def expected_count(self) -> int | None:
        """Number of scenarios, where known in advance (for the progress bar)."""
        return None


def check_utf8_name(name: str, source: str) -> None:
    """Refuse an input name that is not UTF-8 text (shards and manifests store UTF-8).

    A file name of bytes that are not UTF-8 reaches Python decoded with surrogates; it would
    fail deep inside a reader or the manifest writer with a ``UnicodeEncodeError``.

    Raises:
        InvalidValueError: Naming the file (with its odd characters escaped).
    """
    if (err := not_utf8(name)) is not None:
        raise InvalidValueError(f"{source} input {ascii(name)}: the file name is not valid "
                                f"UTF-8 text ({err.reason}); rename it (shards store names "
                                "as UTF-8)") from err


def convert(adapter: SourceAdapter, out_dir: Path, shard_size: int = 1000,
            overwrite: bool = False) -> dict[str, Any]:
    """Run ``adapter`` and write its scenarios as a shard set under ``out_dir``.

    Args:
        adapter: The source.
        out_dir: Output directory of the shard set.
        shard_size: Scenarios per shard.
        overwrite: Replace a shard set made from other inputs or config.

    Returns:
        The manifest written.

    Raises:
        OutputPathError: ``out_dir`` is, lies inside or holds one of the adapter's inputs.
    """
    refuse_overlap(out_dir, {f"{adapter.name} {name}": path
                             for name, path in adapter.input_paths().items()},
                   "output directory")
    fingerprints = adapter.input_fingerprints()
    for name in fingerprints:
        check_utf8_name(name, adapter.name)
    spec = ShardSetSpec(kind="scenarios", config={"source": adapter.name, **adapter.config()},
                        inputs=fingerprints, shard_size=shard_size)
    stream = track(adapter.scenarios(), f"{adapter.name} -> {out_dir}",
                   total=adapter.expected_count())
    return write_scenario_shards(stream, out_dir, spec, overwrite=overwrite)
