# Two questions for the next run of pipelines/ablations/ngsim.yaml, asked on NGSIM val only
# (2026-12-24; test is not evaluated by this file).
#
# 1. Constant-velocity offsets (model.constant_velocity_offsets, teachers/models/misc.py).
#    On val (docs/RESULTS.md, "Diagnosis on val") the baseline row's most probable mode ends
#    worse than constant velocity in every speed bin (minFDE1 2.192 against 2.101; 0.467
#    against 0.378 m under 2 m/s), and so does the MLP of examples/: the network has to learn
#    the constant-velocity extrapolation that the trivial baseline gets for free. With the
#    option every stage-1 output is an offset from that path, so a zero output is the
#    constant-velocity forecast.
# 2. Epochs at lr 0.001: the ablation's best epochs are 19-24 of 24 under the cosine schedule,
#    so its val curve may not have flattened; 36 epochs were only tried at lr 0.002.
#
# Variants, 3 seeds each (0-2), every val window:
#   baseline      the ablation's own t3-baseline checkpoints, evaluated here
#   goal-ref      the ablation's own t3-goal-ref checkpoints ("+ refinement", the members'
#                 recipe and the base of every TTC row), evaluated here
#   baseline-cv   baseline with model.constant_velocity_offsets
#   goal-ref-cv   goal-ref with model.constant_velocity_offsets
#   goal-ref-e36  goal-ref at 36 epochs (cosine schedule over 36)
# The trained variants are pipelines/studies/ngsim-e24-goal-ref.yaml (equal to the ablation's
# rows field by field, tests/test_study_configs.py) with the options shown.
#
# Rules, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val):
#   R1: the next ablation run sets model.constant_velocity_offsets for every row if it lowers
#       the baseline's minFDE1 or goal-ref's brier-minFDE6, and on neither row raises
#       minFDE1, minFDE6 or brier-minFDE6.
#   R2: the next ablation run trains 36 epochs if goal-ref-e36 lowers goal-ref's
#       brier-minFDE6, or lowers its minFDE6 without raising brier-minFDE6.
# Run, then read:
#   teachers pipeline run pipelines/studies/cv-offsets.yaml --jobs 2
#   python bench/summarize_study.py runs/study-cv-offsets --val-only --baseline baseline \
#       --variants baseline,baseline-cv
#   python bench/summarize_study.py runs/study-cv-offsets --val-only --baseline goal-ref \
#       --variants goal-ref,goal-ref-cv,goal-ref-e36
# Cost, measured from the ablation's runs (ablate-timing.json, one core each, 2 at a time):
# 137 s (baseline) and 179 s (goal-ref) of training at 24 epochs, so about 15 min of 2 cores.
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: cv-offsets
workdir: runs/study-cv-offsets
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: baseline-cv, goal: "false", cv: "true", epochs: "24"}
          - {variant: goal-ref-cv, goal: "true", cv: "true", epochs: "24"}
          - {variant: goal-ref-e36, goal: "true", cv: "false", epochs: "36"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.use_goal={goal}", --set,
                  "model.use_refinement={goal}", --set,
                  "model.goal_anchored_completion={goal}", --set,
                  "model.constant_velocity_offsets={cv}", --epochs, "{epochs}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume,
                  --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{data}/val-full", --max-shift, "0", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
      - sweep: [{variant: baseline, row: t3-baseline}, {variant: goal-ref, row: t3-goal-ref}]
        stages:
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/{row}-s{seed}/best.pt", --shards,
                  "{data}/val-full", --max-shift, "0", --name, "{variant}-s{seed}", --out,
                  "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{ab}/runs/{row}-s{seed}/best.pt", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
