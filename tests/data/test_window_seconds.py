"""Windows in seconds: the exact seconds -> steps conversion, the options, the lane crop rule.

``--history-s``/``--future-s``/``--extra-s``/``--stride-s`` convert at the source's rate
(``--sample-rate-hz``, SUMO's fixed 10 Hz); the defaults (2 s + 3 s, 5 extra steps, 1 s
stride) are the old step defaults at 10 Hz, so a default 10 Hz import keeps its bytes; a lane
radius not given grows with the future; the manifest records the rate and window in seconds.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import click
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from teachers.cli.data_options import window_options
from teachers.cli.main import cli
from teachers.data.formats.shards import load_scenarios, window_fields
from teachers.data.sources.base import (
    DEFAULT_LANE_RADIUS_M,
    WindowConfig,
    convert,
    duration_steps,
    lane_radius_for_future_m,
)
from teachers.data.sources.commonroad.adapter import CommonRoadAdapter, CommonRoadConfig
from teachers.errors import WindowDurationError

from .test_commonroad import REAL_SMALL, _document, _lanelet, _obstacle, tiny_scenario_xml

# ----------------------------------------------------------------------------- conversion

STEPS = [
    (10.0, 2.0, 20), (10.0, 3.0, 30), (5.0, 2.0, 10), (5.0, 3.0, 15),
    (10.0, 1.1, 11), (10.0, 8.0, 80), (10.0, 5.0, 50), (10.0, 6.0, 60),  # WOMD, AV2
    (2.5, 2.0, 5), (25.0, 0.04, 1), (10.0, 0.0, 0), (3.0, 2.0, 6), (10.0, 0.3, 3),
]


@pytest.mark.parametrize(("rate", "seconds", "steps"), STEPS,
                         ids=[f"{s}s@{r}Hz" for r, s, _ in STEPS])
def test_duration_steps(rate: float, seconds: float, steps: int) -> None:
    assert duration_steps(seconds, rate, "--future-s") == steps


REFUSED = [
    (10.0, 2.05, "--future-s=2.05 s is 20.5 steps at 10 Hz, expected a whole number of steps "
                 "(a multiple of 0.1 s)"),
    (5.0, 0.5, "--future-s=0.5 s is 2.5 steps at 5 Hz"),
    (2.5, 3.0, "--future-s=3 s is 7.5 steps at 2.5 Hz"),
    (10.0, -1.0, "--future-s=-1.0 s, expected a finite duration >= 0"),
    (10.0, math.nan, "--future-s=nan s"),
    (0.0, 2.0, "--future-s: sample rate 0.0 Hz, expected a finite number > 0"),
]


@pytest.mark.parametrize(("rate", "seconds", "message"), REFUSED,
                         ids=["2.05s@10Hz", "0.5s@5Hz", "3s@2.5Hz", "negative", "nan",
                              "rate-0"])
def test_duration_steps_refuses(rate: float, seconds: float, message: str) -> None:
    with pytest.raises(WindowDurationError) as info:
        duration_steps(seconds, rate, "--future-s")
    assert message in str(info.value)


@given(steps=st.integers(0, 10_000), rate=st.sampled_from([1.0, 2.0, 2.5, 5.0, 10.0, 12.5,
                                                           25.0, 30.0]))
def test_duration_steps_round_trips(steps: int, rate: float) -> None:
    assert duration_steps(steps / rate, rate, "x") == steps


# ----------------------------------------------------------------------------- lane radius

RADII = [(0.5, 80.0), (3.0, 80.0), (3.5, 92.5), (6.0, 155.0), (8.0, 205.0), (10.0, 255.0)]


@pytest.mark.parametrize(("future_s", "radius_m"), RADII, ids=[f"{s}s" for s, _ in RADII])
def test_lane_radius_rule(future_s: float, radius_m: float) -> None:
    assert lane_radius_for_future_m(future_s) == radius_m


def test_lane_radius_is_the_old_default_at_three_seconds() -> None:
    # 30 steps at 10 Hz and 15 at 5 Hz are exactly 3 s: the float the old shards hold.
    assert lane_radius_for_future_m(30 / 10.0) == WindowConfig().lane_radius_m == 80.0
    assert lane_radius_for_future_m(15 / 5.0) == DEFAULT_LANE_RADIUS_M


@given(st.floats(0.0, 100.0), st.floats(0.0, 100.0))
def test_lane_radius_grows_and_keeps_a_25_mps_vehicle_inside(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert lane_radius_for_future_m(lo) <= lane_radius_for_future_m(hi)
    assert lane_radius_for_future_m(hi) >= 25.0 * hi


# ----------------------------------------------------------------------------- the options


@click.command()
@window_options()
@click.option("--sample-rate-hz", type=float, default=10.0)
def _probe(window: WindowConfig, sample_rate_hz: float) -> None:
    click.echo(f"{dataclasses.astuple(window)} {sample_rate_hz:g}")


OPTIONS = [
    ([], "(20, 30, 5, 10, 80.0) 10"),
    (["--history-steps", "20", "--future-steps", "30", "--extra-steps", "5", "--stride", "10",
      "--lane-radius-m", "80"], "(20, 30, 5, 10, 80.0) 10"),
    (["--history-s", "2", "--future-s", "3", "--extra-s", "0.5", "--stride-s", "1"],
     "(20, 30, 5, 10, 80.0) 10"),
    (["--sample-rate-hz", "5"], "(10, 15, 5, 5, 80.0) 5"),
    (["--sample-rate-hz", "5", "--history-s", "4", "--future-s", "6"],
     "(20, 30, 5, 5, 155.0) 5"),
    (["--future-s", "6"], "(20, 60, 5, 10, 155.0) 10"),
    (["--future-steps", "80"], "(20, 80, 5, 10, 205.0) 10"),
    (["--future-s", "6", "--lane-radius-m", "80"], "(20, 60, 5, 10, 80.0) 10"),
    (["--future-s", "2", "--lane-radius", "30"], "(20, 20, 5, 10, 30.0) 10"),
    (["--stride-steps", "3", "--extra-s", "0"], "(20, 30, 0, 3, 80.0) 10"),
]


@pytest.mark.parametrize(("args", "expected"), OPTIONS,
                         ids=["defaults", "steps-spelling", "seconds-spelling", "5Hz-defaults",
                              "5Hz-exiD-window", "6s-future", "80-steps", "radius-given",
                              "radius-given-small", "stride-steps"])
def test_window_options(args: list[str], expected: str) -> None:
    done = CliRunner().invoke(_probe, args)
    assert done.exit_code == 0, done.output
    assert done.output.strip() == expected


BAD_OPTIONS = [
    (["--history-s", "2", "--history-steps", "20"],
     "--history-s and --history-steps both set history_steps; pass one"),
    (["--stride-s", "1", "--stride", "10"], "--stride-s and --stride both set stride_steps"),
    (["--future-s", "2.05"], "--future-s=2.05 s is 20.5 steps at 10 Hz"),
    (["--sample-rate-hz", "2.5"],
     "--future-s=3 s is 7.5 steps at 2.5 Hz, expected a whole number of steps (a multiple of "
     "0.4 s) (its default; pass --future-s or --future-steps)"),
    (["--history-s", "0.1"], "history_steps=1, expected an int >= 2 (at 10 Hz)"),
    (["--future-s", "0"], "--future-s"),
]


@pytest.mark.parametrize(("args", "message"), BAD_OPTIONS,
                         ids=["history-both", "stride-both", "not-whole", "default-not-whole",
                              "too-short", "zero"])
def test_window_options_refuse(args: list[str], message: str) -> None:
    done = CliRunner().invoke(_probe, args)
    assert done.exit_code == 2, done.output
    assert message in " ".join(done.output.split())


def test_simulate_converts_at_sumo_rate_before_simulating(tmp_path: Path) -> None:
    base = ["data", "simulate", "--out", str(tmp_path / "sim")]
    done = CliRunner().invoke(cli, [*base, "--future-s", "2.05"])
    assert done.exit_code == 2 and "20.5 steps at 10 Hz" in done.output
    done = CliRunner().invoke(cli, [*base, "--future-s", "3", "--future-steps", "30"])
    assert done.exit_code == 2 and "--future-s and --future-steps both set" in done.output
    assert not (tmp_path / "sim").exists()


# ----------------------------------------------------------------------------- imports


def _import(inputs: list[Path], out: Path, *extra: str) -> dict:
    done = CliRunner().invoke(cli, ["data", "import", "commonroad", *map(str, inputs),
                                    "--out", str(out), "--split", "all", "--workers", "1",
                                    *extra], catch_exceptions=False)
    assert done.exit_code == 0, done.output
    return dict(json.loads((out / "manifest.json").read_text()))


def test_five_hertz_import_defaults_to_two_plus_three_seconds(tmp_path: Path) -> None:
    path = tmp_path / "ZAM_Test-1_1_T-1.xml"
    path.write_text(tiny_scenario_xml())
    manifest = _import([path], tmp_path / "out", "--sample-rate-hz", "5")
    scenarios = load_scenarios(tmp_path / "out")
    # 10 Hz tracks keep every second step. W = 10 + 15 + 5 = 30, stride 5: obstacle 10
    # (38 steps) -> starts 0, 5; 11 (steps 0..14, 18..49) -> 18; 13 (27 steps) -> none. Ids
    # name the start in the file's own steps (x 2).
    assert [sc.scenario_id for sc in scenarios] == [
        "ZAM_Test-1_1_T-1/10/0", "ZAM_Test-1_1_T-1/10/10", "ZAM_Test-1_1_T-1/11/36"]
    assert {(sc.sample_rate_hz, sc.history_steps, sc.future_steps) for sc in scenarios} == \
        {(5.0, 10, 15)}
    assert {k: manifest[k] for k in ("sample_rate_hz", "history_steps", "future_steps",
                                     "history_s", "future_s")} == {
        "sample_rate_hz": 5.0, "history_steps": 10, "future_steps": 15, "history_s": 2.0,
        "future_s": 3.0}
    config = manifest["config"]
    assert (config["history_steps"], config["future_steps"], config["extra_steps"],
            config["stride_steps"], config["lane_radius_m"]) == (10, 15, 5, 5, 80.0)


def test_ten_hertz_defaults_keep_their_bytes(ngsim_dir: Path, tmp_path: Path) -> None:
    """Default, steps and seconds spellings and the config made in code: the same shard set."""
    inputs = [ngsim_dir / name for name in REAL_SMALL]
    default = _import(inputs, tmp_path / "default")
    steps = _import(inputs, tmp_path / "steps", "--history-steps", "20", "--future-steps",
                    "30", "--extra-steps", "5", "--stride", "10", "--lane-radius-m", "80")
    seconds = _import(inputs, tmp_path / "seconds", "--history-s", "2", "--future-s", "3",
                      "--stride-s", "1")
    code = convert(CommonRoadAdapter(inputs, CommonRoadConfig()), tmp_path / "code")
    assert default["num_rows"] == 8
    assert default == steps == seconds == code
    assert (default["history_s"], default["future_s"], default["sample_rate_hz"]) == \
        (2.0, 3.0, 10.0)
    for name in ("steps", "seconds", "code"):
        for shard in default["shards"]:
            assert (tmp_path / name / shard["name"]).read_bytes() == \
                (tmp_path / "default" / shard["name"]).read_bytes(), (name, shard["name"])
        assert (tmp_path / name / "manifest.json").read_bytes() == \
            (tmp_path / "default" / "manifest.json").read_bytes(), name


def test_longer_future_widens_the_lane_crop(tmp_path: Path) -> None:
    """One car at 1 m per step along lanelet 1 (x 0..200 m), lanelet 3 from x = 200 m on.

    2 s + 6 s windows (W = 80, stride 10) start at 0, 10, ..., 120 and end their history at
    x = start + 19. Sized to 6 s (155 m) the crop reaches lanelet 3 from x >= 45 (starts 30 ..
    120: 10 windows); the old 80 m, given explicitly, from x >= 120 (starts 110, 120).
    """
    path = tmp_path / "ZAM_Long-1_1_T-1.xml"
    path.write_text(_document(_lanelet(1, 0.0, succ=(3,)) + _lanelet(3, 0.0, 200.0, 400.0,
                                                                     pred=(1,))
                              + _obstacle(10, list(range(200)), "2018b"),
                              name="ZAM_Long-1_1_T-1"))
    window = ("--future-s", "6", "--extra-s", "0")
    sized = _import([path], tmp_path / "sized", *window)
    given_80 = _import([path], tmp_path / "given", *window, "--lane-radius-m", "80")
    assert sized["config"]["lane_radius_m"] == 155.0
    assert given_80["config"]["lane_radius_m"] == 80.0
    assert (sized["history_s"], sized["future_s"]) == (2.0, 6.0)

    def reaching(out: Path) -> list[int]:
        return [sc.source_ids["start_step"] for sc in load_scenarios(out)
                if 3 in sc.lanes.lane_ids.tolist()]

    assert sized["num_rows"] == given_80["num_rows"] == 13
    assert reaching(tmp_path / "sized") == list(range(30, 121, 10))
    assert reaching(tmp_path / "given") == [110, 120]


@pytest.mark.parametrize(("command", "sample", "window"), [
    ("av2", "av2-sample", (50, 60, 5.0, 6.0)),
    ("womd", "womd-sample", (11, 80, 1.1, 8.0)),
], ids=["av2-5+6s", "womd-1.1+8s"])
def test_fixed_conventions_are_recorded(shared_data: Path, tmp_path: Path, command: str,
                                        sample: str, window: tuple) -> None:
    """Argoverse 2 and Waymo Open Motion keep their windows (and their 100 m lane crop)."""
    out = tmp_path / command
    done = CliRunner().invoke(cli, ["data", "import", command, str(shared_data / sample),
                                    "--out", str(out)], catch_exceptions=False)
    assert done.exit_code == 0, done.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert (manifest["sample_rate_hz"], manifest["history_steps"], manifest["future_steps"],
            manifest["history_s"], manifest["future_s"]) == (10.0, *window)
    assert manifest["config"]["lane_radius_m"] == 100.0


# ----------------------------------------------------------------------------- manifest

FIELDS = [
    ([], {}),
    ([(10.0, 20, 30)] * 3, {"sample_rate_hz": 10.0, "history_steps": 20, "future_steps": 30,
                            "history_s": 2.0, "future_s": 3.0}),
    ([(10.0, 11, 80)], {"sample_rate_hz": 10.0, "history_steps": 11, "future_steps": 80,
                        "history_s": 1.1, "future_s": 8.0}),
    ([(10.0, 50, 60), (10.0, 50, 30)], {"sample_rate_hz": 10.0, "history_steps": 50,
                                        "future_steps": [30, 60], "history_s": 5.0,
                                        "future_s": [3.0, 6.0]}),
    ([(10.0, 20, 30), (5.0, 10, 15)], {"sample_rate_hz": [5.0, 10.0], "history_steps": [10, 20],
                                       "future_steps": [15, 30], "history_s": 2.0,
                                       "future_s": 3.0}),
]


@pytest.mark.parametrize(("windows", "expected"), FIELDS,
                         ids=["empty", "ngsim", "womd", "two-futures", "two-rates"])
def test_window_fields(windows: list[tuple[float, int, int]], expected: dict) -> None:
    assert window_fields(windows) == expected


# ----------------------------------------------------------------------------- WOMD future


def _shard_bytes(out: Path) -> list[bytes]:
    return [p.read_bytes() for p in sorted(out.glob("shard-*.parquet"))]


def test_womd_future_in_seconds_or_steps(shared_data: Path, tmp_path: Path) -> None:
    """``--future-s`` converts at WOMD's 10 Hz; it and ``--future-steps`` give the same bytes,
    and the default (8 s, 80 steps) keeps the bytes of an import that names neither."""
    sample = str(shared_data / "womd-sample")

    def run(name: str, *args: str) -> Path:
        out = tmp_path / name
        done = CliRunner().invoke(cli, ["data", "import", "womd", sample, "--out", str(out),
                                        *args], catch_exceptions=False)
        assert done.exit_code == 0, done.output
        return out

    default = run("default")
    assert _shard_bytes(run("8s", "--future-s", "8")) == _shard_bytes(default)
    seconds, steps = run("3s", "--future-s", "3"), run("30", "--future-steps", "30")
    assert _shard_bytes(seconds) == _shard_bytes(steps) != _shard_bytes(default)
    assert (seconds / "manifest.json").read_bytes() == (steps / "manifest.json").read_bytes()
    manifest = json.loads((seconds / "manifest.json").read_text())
    assert (manifest["history_s"], manifest["future_s"], manifest["future_steps"]) == \
        (1.1, 3.0, 30)


@pytest.mark.parametrize(("args", "message"), [
    (["--future-s", "3", "--future-steps", "30"], "--future-s and --future-steps both set"),
    (["--future-s", "2.05"], "20.5 steps at 10 Hz"),
    (["--future-s", "8.1"], "0.0<x<=8.0"),
    (["--future-s", "0"], "0.0<x<=8.0"),
    (["--future-steps", "81"], "1<=x<=80"),
], ids=["both", "not-whole-steps", "past-8s", "zero", "81-steps"])
def test_womd_future_options_refuse(shared_data: Path, tmp_path: Path, args: list[str],
                                    message: str) -> None:
    out = tmp_path / "out"
    done = CliRunner().invoke(cli, ["data", "import", "womd", str(shared_data / "womd-sample"),
                                    "--out", str(out), *args])
    assert done.exit_code == 2, done.output
    assert message in " ".join(done.output.split()), done.output
    assert not out.exists()
