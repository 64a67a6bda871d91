import shutil
from pathlib import Path

import pytest

from teachers.errors import ConfigError
from teachers.pipeline.runner import StageFailedError, load_pipeline, run_pipeline
from teachers.pipeline.spec import dependencies

from ..train.conftest import write_synthetic


def _stages(tmp_path: Path, text: str) -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return [(s.name, s.run, s.inputs) for s in load_pipeline(path, Path("w")).stages]


@pytest.mark.parametrize(("text", "expected"), [
    ("stages:\n  - name: 't-{recipe}-s{seed}'\n    sweep: {seed: [0, 1], recipe: [a, b]}\n"
     "    run: [train, '{recipe}', '{seed}']\n",
     [("t-a-s0", ("train", "a", "0"), ()), ("t-b-s0", ("train", "b", "0"), ()),
      ("t-a-s1", ("train", "a", "1"), ()), ("t-b-s1", ("train", "b", "1"), ())]),
    ("stages:\n  - name: 'e-{m}'\n    sweep: [{m: x, i: 3}, {m: y, i: 4}]\n"
     "    run: [eval, '{i}']\n    inputs: ['{workdir}/{m}']\n",
     [("e-x", ("eval", "3"), ("w/x",)), ("e-y", ("eval", "4"), ("w/y",))]),
    ("stages:\n  - sweep: {split: [train, test]}\n    stages:\n"
     "      - {name: 'p-{split}', run: [predict, '{split}']}\n"
     "      - {name: 'c-{split}', run: [cluster, '{split}']}\n",
     [("p-train", ("predict", "train"), ()), ("c-train", ("cluster", "train"), ()),
      ("p-test", ("predict", "test"), ()), ("c-test", ("cluster", "test"), ())]),
    ("vars: {seed: 9}\nstages:\n  - name: 'r-{seed}'\n    sweep: {seed: [1]}\n"
     "    run: [x, '{seed}']\n  - {name: after, run: [x, '{seed}']}\n",
     [("r-1", ("x", "1"), ()), ("after", ("x", "9"), ())]),
    ("stages:\n  - name: 'r-{t}'\n    sweep: [{t: ''}, {t: tg}]\n    run: [x]\n"
     "    inputs: [a, '{t}']\n",
     [("r-", ("x",), ("a",)), ("r-tg", ("x",), ("a", "tg"))]),
], ids=["grid-2x2", "list", "group", "shadows-vars", "empty-input-dropped"])
def test_sweep_expansion(tmp_path: Path, text: str,
                         expected: list[tuple[str, tuple[str, ...], tuple[str, ...]]]) -> None:
    assert _stages(tmp_path, text) == expected


def test_sweep_values_take_the_placeholders_around_them(tmp_path: Path) -> None:
    text = ("vars: {d: data}\nstages:\n  - sweep: {split: [val]}\n    stages:\n"
            "      - name: 'e-{m}'\n        sweep: [{m: x, ckpt: '{workdir}/runs/{split}/best.pt',"
            " src: '{d}/{split}'}]\n        run: [eval, '{ckpt}']\n        inputs: ['{src}']\n")
    assert _stages(tmp_path, text) == [("e-x", ("eval", "w/runs/val/best.pt"), ("data/val",))]


def test_a_sweep_value_under_the_workdir_waits_for_its_writer(tmp_path: Path) -> None:
    # The ablation's evaluation stages name each run's checkpoint in a sweep value
    # ("{workdir}/runs/<run>/best.pt"); left unsubstituted, the stage did not wait for the
    # batched training that writes it.
    path = tmp_path / "p.yaml"
    path.write_text("stages:\n"
                    "  - {name: train, run: [x], outputs: ['{workdir}/runs/a/best.pt']}\n"
                    "  - name: 'eval-{run}'\n"
                    "    sweep: [{run: a, ckpt: '{workdir}/runs/a/best.pt'}]\n"
                    "    run: [y]\n    inputs: ['{ckpt}']\n")
    stages = load_pipeline(path, tmp_path / "w").stages
    assert stages[1].inputs == (str(tmp_path / "w/runs/a/best.pt"),)
    assert dependencies(stages)["eval-a"] == {"train"}


@pytest.mark.parametrize(("text", "needle"), [
    ("stages:\n  - {name: a, sweep: {seed: [0, 1]}, run: [x, '{seed}']}\n", "duplicated"),
    ("stages:\n  - {name: 'a{seed}', sweep: {seed: []}, run: [x]}\n", "non-empty list"),
    ("stages:\n  - {name: 'a{seed}', sweep: 3, run: [x]}\n", "mapping of lists"),
    ("stages:\n  - {name: 'a{workdir}', sweep: {workdir: [a]}, run: [x]}\n", "workdir"),
    ("stages:\n  - {name: a, run: [x], after: [b]}\n  - {name: b, run: [x]}\n",
     "not an earlier stage"),
    ("stages:\n  - {sweep: {s: [1]}, stages: [{name: 'a{s}', run: [x]}], run: [x]}\n",
     "'sweep' and 'stages' only"),
    ("stages:\n  - {name: 'a{m}', sweep: [{m: x, c: '{m}/y'}], run: [x, '{c}']}\n",
     r"sweep value c='\{m\}/y'.*unknown placeholder \{m\}"),
], ids=["name-lacks-variable", "empty-values", "bad-form", "workdir", "after-later",
        "group-keys", "value-names-its-own-sweep"])
def test_bad_sweeps(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_pipeline(path)


def test_dependencies_by_paths_and_after(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(
        "stages:\n"
        "  - {name: 'm-{i}', sweep: {i: [0, 1]}, run: [x], outputs: ['{workdir}/ens/m{i}']}\n"
        "  - {name: record, run: [x], inputs: ['{workdir}/ens/m0/best.pt', '{workdir}/ens/m1']}\n"
        "  - {name: 'p-{i}', sweep: {i: [0, 1]}, run: [x], inputs: ['{workdir}/ens/m{i}']}\n"
        "  - {name: report, run: [x], after: ['p-{i}']}\n"
        "  - {name: lone, run: [x], inputs: ['{workdir}/ens2']}\n")
    deps = dependencies(load_pipeline(path, Path("w")).stages)
    assert deps == {"m-0": set(), "m-1": set(), "record": {"m-0", "m-1"}, "p-0": {"m-0"},
                    "p-1": {"m-1"}, "report": {"p-0", "p-1"}, "lone": set()}


SUBSETS = """
stages:
  - name: "cut-{src}"
    sweep: {src: [a, b]}
    run: [ablate, subset, "{data}/{src}", --count, "4", --out, "{workdir}/cut-{src}"]
    inputs: ["{data}/{src}"]
    outputs: ["{workdir}/cut-{src}"]
  - name: "one-{src}"
    sweep: {src: [a, b]}
    run: [ablate, subset, "{workdir}/cut-{src}", --count, "1", --out, "{workdir}/one-{src}"]
    inputs: ["{workdir}/cut-{src}"]
    outputs: ["{workdir}/one-{src}"]
"""


def test_parallel_sweep_reruns_what_changed(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_synthetic(data / "a", 6, 0)
    write_synthetic(data / "b", 6, 1)
    path = tmp_path / "p.yaml"
    path.write_text(f"vars: {{data: {data}}}\n" + SUBSETS)
    spec = load_pipeline(path, tmp_path / "w")
    timing: dict[str, tuple[float, float]] = {}
    ran = run_pipeline(spec, echo=lambda _: None, jobs=2,
                       on_done=lambda s, t0, dt: timing.update({s.name: (t0, t0 + dt)}))
    assert sorted(ran) == ["cut-a", "cut-b", "one-a", "one-b"]
    # A sweep stage that reads another's outputs starts after it finished.
    for src in "ab":
        assert ran.index(f"one-{src}") > ran.index(f"cut-{src}")
        assert timing[f"one-{src}"][0] >= timing[f"cut-{src}"][1]
    assert run_pipeline(spec, echo=lambda _: None, jobs=2) == []
    # New input data of one point re-runs that point's stages only.
    shutil.rmtree(data / "b")
    write_synthetic(data / "b", 6, 2)
    assert run_pipeline(spec, echo=lambda _: None, jobs=2) == ["cut-b", "one-b"]


def test_parallel_failure_stops_dependents(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("stages:\n  - {name: bad, run: [data, inspect, /no/such/dir]}\n"
                    "  - {name: next, run: [data, inspect, /no/such/dir], after: [bad]}\n")
    lines: list[str] = []
    with pytest.raises(StageFailedError, match="bad.log"):
        run_pipeline(load_pipeline(path, tmp_path / "w"), echo=lines.append, jobs=2)
    assert not (tmp_path / "w" / "logs" / "next.log").exists()
    assert any("/no/such/dir" in line for line in lines)  # the log's tail is shown
