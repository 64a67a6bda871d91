"""The ablation study: one config file -> a pipeline of every run of the ablations -> a report.

Reproduces, at a configurable scale, the paper's Table 3 (components), Table 4 (matching x
similarity of the temporal consistency), the teacher-number study (J), the ensemble-size study
(N), Table 5 (consistency and Teacher-Target Constraints as plug-ins on a second backbone),
Fig. 4 (temporal inconsistency against the shift s) and the ensemble against its best member
and the student trained with it.

- :mod:`~teachers.ablate.config`: the config file (``pipelines/ablations/*.yaml``).
- :mod:`~teachers.ablate.plan`: recipes (table rows) -> distinct runs; the report's tables.
- :mod:`~teachers.ablate.stages`: the study as a pipeline file for the pipeline runner
  (import, members, predictions, teacher targets per J and N draw, every run, evaluations),
  and ``teachers ablate CONFIG``: generate it, run it, report.
- :mod:`~teachers.ablate.jobs`: what no generic command does (train + evaluate one run,
  evaluate a member or a teacher-target set on every split), behind internal subcommands.
- :mod:`~teachers.ablate.results`: what finished, read back from the result files (runs,
  members, teacher targets, the hardware and sample rate they ran with, stale runs).
- :mod:`~teachers.ablate.statistics`: means over seeds, differences and their standard
  errors, and the verdict rules.
- :mod:`~teachers.ablate.render`: the Markdown report (one spec per table) and its figures.

The protocol: every choice (best epoch, by the trainer's ``select_metric``; the best member)
is made on the val split; every table is on the *report split*, the test split when there is
one (``data.test_fraction`` or ``data.test``), val otherwise (and the report says so).

A row is a *recipe* (overrides of the base config); rows of different tables with the same
final config (e.g. Table 3 "+ spatial" and Table 4 bidirectional/FDE) share one run directory.
Every run directory holds ``result.json`` (metrics, inconsistency curve, wall times) once it is
done; the report is rebuilt from those files only, so what it shows is what was measured.
"""

from teachers.ablate.config import (
    DEFAULT_TARGETS,
    AblationConfig,
    DataSpec,
    EnsembleSpec,
    load_ablation_config,
)
from teachers.ablate.jobs import augment_teacher_targets, split_metrics
from teachers.ablate.plan import Recipe, Row, RunSpec, plan_runs, recipes, tables, targets_dir
from teachers.ablate.render import MetricTable, render_report, table_specs, write_outputs
from teachers.ablate.results import Outcome, collect, stale_runs
from teachers.ablate.stages import ablation_pipeline, command_line, run_ablation
from teachers.ablate.statistics import (
    claim_verdict,
    direction,
    judge_target,
    mean_difference,
    mean_std,
)

__all__ = ["DEFAULT_TARGETS", "AblationConfig", "DataSpec", "EnsembleSpec", "MetricTable",
           "Outcome", "Recipe", "Row", "RunSpec", "ablation_pipeline", "augment_teacher_targets",
           "claim_verdict", "collect", "command_line", "direction", "judge_target",
           "load_ablation_config", "mean_difference", "mean_std", "plan_runs", "recipes",
           "render_report", "run_ablation", "split_metrics", "stale_runs", "table_specs",
           "tables", "targets_dir", "write_outputs"]
