"""Same bytes before and after a refactoring: run fixed pipelines, list every output's SHA-256.

Two pipelines run through the real CLI (``python -m teachers``) under ``ROOT``:

- ``tiny``: the determinism suite's pipeline (simulate -> ensemble-train 2 tiny members ->
  predict -> cluster -> student -> evaluate, :func:`tests.faults.conftest.run_pipeline`);
- ``ngsim``: NGSIM CommonRoad import (4 real files of ``../shared/data/ngsim-commonroad``)
  -> ensemble-train 2 tiny members -> predict -> cluster;
- ``ablate``: ``teachers ablate pipelines/ablations/tiny.yaml`` on synthetic shards (every
  row, the report's Markdown and its figures), as ``tests/test_ablate.py`` runs it.

Every compared file (the determinism suite's rule: no temp files, timings or logs) is hashed;
checkpoints are hashed entry by entry (their zip CRCs cover nothing else). Outputs embed
absolute paths, so compare listings made under the same ``ROOT``::

    git worktree add /tmp/base HEAD~1
    PYTHONPATH=/tmp/base python bench/same_bytes.py /tmp/same-bytes > before.txt
    python bench/same_bytes.py /tmp/same-bytes > after.txt
    diff before.txt after.txt && echo identical

``PYTHONPATH`` picks the code under test (the CLI runs as ``python -m teachers``).
"""

from __future__ import annotations

import hashlib
import shutil
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.faults.conftest import run_pipeline, tiny_sets  # noqa: E402
from tests.faults.killer import cli, fast_env, is_ignored, run_once  # noqa: E402

NGSIM = REPO.parent / "shared" / "data" / "ngsim-commonroad"
NGSIM_FILES = ("USA_US101-1_2_T-1.xml", "USA_Peach-4_6_T-1.xml", "USA_Lanker-1_10_T-1.xml",
               "USA_US101-22_1_T-1.xml")


def run_ngsim(root: Path) -> list[str]:
    """NGSIM import -> ensemble-train -> predict -> cluster under ``root``."""
    root.mkdir(parents=True)
    files = [str(NGSIM / name) for name in NGSIM_FILES]
    data, ens, pred, targets = root / "data", root / "ens", root / "pred", root / "targets"
    stages = [
        ["data", "import", "commonroad", *files, "--out", str(data)],
        ["ensemble-train", *tiny_sets(), "--train", str(data), "--val", str(data), "--epochs",
         "1", "--members", "2", "--backend", "serial", "--out", str(ens)],
        ["predict", "--ensemble", str(ens), "--shards", str(data), "--batch-size", "8",
         "--backend", "serial", "--out", str(pred)],
        ["cluster", "--predictions", str(pred), "--J", "6", "--out", str(targets)],
    ]
    for args in stages:
        done = run_once(cli(*args), root, fast_env(), timeout_s=600)
        if done.returncode != 0:
            return [f"teachers {' '.join(args[:3])} exited {done.returncode}: "
                    f"{done.stderr[-2000:]}"]
    return []


def run_ablation(root: Path) -> list[str]:
    """The tiny ablation (train -> members -> teachers -> rows -> report) under ``root``."""
    from tests.train.conftest import write_synthetic

    root.mkdir(parents=True)
    sets = [write_synthetic(root / name, count, seed)
            for name, count, seed in (("train", 32, 0), ("val", 12, 1), ("test", 10, 2))]
    args = ["ablate", str(REPO / "pipelines" / "ablations" / "tiny.yaml"), "--workdir",
            str(root / "work"), "--jobs", "1", "--train", str(sets[0]), "--val", str(sets[1]),
            "--test", str(sets[2]), "--report", str(root / "RESULTS.md"), "--figure",
            str(root / "fig4.png")]
    done = run_once(cli(*args), root, fast_env(), timeout_s=900)
    if done.returncode != 0:
        return [f"teachers ablate exited {done.returncode}: {done.stderr[-2000:]}"]
    return []


def digest(path: Path) -> str:
    """SHA-256 of a file; of each entry for a torch checkpoint (a zip archive)."""
    data = path.read_bytes()
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            parts = sorted((name.split("/", 1)[-1], archive.read(name))
                           for name in archive.namelist())
        h = hashlib.sha256()
        for name, blob in parts:
            h.update(name.encode() + b"\0" + hashlib.sha256(blob).digest())
        return "zip:" + h.hexdigest()
    return hashlib.sha256(data).hexdigest()


def main(root: Path) -> int:
    if root.exists():
        shutil.rmtree(root)
    failures = run_pipeline(root / "tiny") + run_ngsim(root / "ngsim") + \
        run_ablation(root / "ablate")
    for failure in failures:
        print(failure, file=sys.stderr)
    for path in sorted(root.rglob("*")):
        if path.is_file() and not is_ignored(path):
            print(f"{digest(path)}  {path.relative_to(root)}")
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: same_bytes.py ROOT")
    sys.exit(main(Path(sys.argv[1])))
