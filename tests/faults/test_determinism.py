"""Determinism: the same seeds on the CPU give the same bytes, end to end, run twice.

The session fixture ``pipeline_inputs`` runs a small pipeline (simulate 20 s of SUMO traffic ->
ensemble-train 2 tiny members -> predict -> cluster -> train a student with the targets ->
evaluate members, student and targets; see :func:`tests.faults.conftest.run_pipeline`) in
``root/run`` and keeps a copy in ``root/first``. Here ``root/run`` is deleted and the pipeline
runs again from scratch in the same place; every output file of the two runs is then compared
byte for byte, except ``timing.csv`` and logs (documented in docs/FAULTS.md). Same place,
because configs record their data paths as absolute paths by design (ensemble members may run
on other workers) and checkpoints, config hashes and manifests' input hashes follow from them;
that outputs do not depend on their own output directory is checked by the kill suite, whose
reference and resumed runs write to different directories.
"""

from __future__ import annotations

import shutil

from tests.faults.conftest import PipelineInputs, Tally, run_pipeline
from tests.faults.killer import compare_trees, tree_bytes


def test_same_seed_gives_identical_bytes_twice(pipeline_inputs: PipelineInputs,
                                               tally: Tally) -> None:
    run, first = pipeline_inputs.root / "run", pipeline_inputs.root / "first"
    shutil.rmtree(run)
    failures = run_pipeline(run)
    assert not failures, failures
    compared = tree_bytes(first)
    diffs = compare_trees(first, run)
    tally.determinism = (f"{len(compared)} files compared, "
                         f"{'all identical' if not diffs else f'{len(diffs)} differ'}")
    assert not diffs, diffs
    # The comparison covered every stage's outputs, checkpoints and metrics included.
    names = set(compared)
    for expected in ("sim/manifest.json", "ens/ensemble.json", "targets/manifest.json",
                     "student/best.pt", "student/metrics.csv", "eval/metrics.json"):
        assert expected in names, expected
    assert any(n.startswith("pred/") and n.endswith(".parquet") for n in names)
    assert any(n.endswith("checkpoints/epoch-001.pt") for n in names)
