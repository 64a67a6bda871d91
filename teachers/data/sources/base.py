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

from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M, Scenario
from teachers.data.formats.shards import ShardSetSpec, file_sha256, write_scenario_shards
from teachers.errors import ConfigError, InvalidValueError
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


@dataclass(frozen=True)
class WindowConfig:
    """How a recording is cut into forecasting windows, and which lanes each window keeps.

    A window is ``W = M + T + extra`` consecutive steps of its focal vehicle; a vehicle's
    windows start ``stride_steps`` apart. Each field's bound is its ``Bound`` in the field
    metadata (``dataclasses.fields(WindowConfig)``), which :meth:`__post_init__` checks and the
    command-line options (:func:`teachers.cli.options.window_options`) read.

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
    lane_radius_m: float = _window_field(80.0, Bound(0.0, MAX_ABS_COORDINATE_M, low_open=True))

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
    try:
        name.encode("utf-8")
    except UnicodeEncodeError as err:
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
