"""WindowConfig: its bounds, and the data CLI options that read defaults and bounds from it."""

from __future__ import annotations

import dataclasses
import math

import click
import pytest
from click.testing import CliRunner

from teachers.cli.data_options import window_options
from teachers.data.sources.base import Bound, WindowConfig
from teachers.errors import ConfigError

BOUNDS = [
    (Bound(2), 2, True), (Bound(2), 1, False), (Bound(0), 0, True),
    (Bound(0.0, 1e7, low_open=True), 0.0, False), (Bound(0.0, 1e7, low_open=True), 1e7, True),
    (Bound(0.0, 1e7, low_open=True), 1.1e7, False), (Bound(0.0), math.nan, False),
]


@pytest.mark.parametrize(("bound", "value", "inside"), BOUNDS,
                         ids=["at-low", "below-low", "zero", "open-low", "at-high", "above-high",
                              "nan"])
def test_bound_contains(bound: Bound, value: float, inside: bool) -> None:
    assert bound.contains(value) is inside


WINDOW_CASES = [
    ({}, None),
    ({"history_steps": 2, "future_steps": 1, "extra_steps": 0, "stride_steps": 1}, None),
    ({"history_steps": 1}, "history_steps=1, expected an int >= 2"),
    ({"future_steps": 0}, "future_steps=0"),
    ({"extra_steps": -1}, "extra_steps=-1"),
    ({"stride_steps": 2.0}, "stride_steps=2.0, expected an int"),
    ({"history_steps": True}, "history_steps=True"),
    ({"lane_radius_m": 0.0}, "lane_radius_m=0.0, expected a finite number in (0, 1e+07]"),
    ({"lane_radius_m": math.inf}, "lane_radius_m=inf"),
    ({"lane_radius_m": 100}, None),
]


@pytest.mark.parametrize(("overrides", "message"), WINDOW_CASES,
                         ids=["defaults", "smallest", "history-1", "future-0", "extra-negative",
                              "stride-float", "history-bool", "radius-0", "radius-inf",
                              "radius-int"])
def test_window_config_bounds(overrides: dict, message: str | None) -> None:
    if message is None:
        assert WindowConfig(**overrides).window_steps > 0
        return
    with pytest.raises(ConfigError) as info:
        WindowConfig(**overrides)
    assert message in str(info.value)


@click.command()
@window_options(sample_rate_hz=10.0)
@click.option("--other", default=1)
def _probe(window: WindowConfig, other: int) -> None:
    click.echo(f"{dataclasses.astuple(window)} {other}")


def test_window_options_defaults_come_from_the_dataclass() -> None:
    done = CliRunner().invoke(_probe, [])
    assert done.exit_code == 0, done.output
    assert done.output.strip() == f"{dataclasses.astuple(WindowConfig())} 1"


@pytest.mark.parametrize(("args", "flag"), [
    (["--history-steps", "1"], "--history-steps"), (["--stride", "0"], "--stride"),
    (["--lane-radius-m", "0"], "--lane-radius-m"), (["--lane-radius", "2e7"], "--lane-radius"),
], ids=["history-1", "stride-0", "radius-0", "radius-above"])
def test_window_options_refuse_out_of_bounds_at_parse_time(args: list[str], flag: str) -> None:
    done = CliRunner().invoke(_probe, args)
    assert done.exit_code == 2 and flag in done.output


def test_window_options_pass_values() -> None:
    done = CliRunner().invoke(_probe, ["--history-steps", "8", "--stride", "3",
                                       "--lane-radius", "12.5", "--other", "4"])
    assert done.exit_code == 0, done.output
    assert done.output.strip() == "(8, 30, 5, 3, 12.5) 4"
