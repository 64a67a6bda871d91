# The constant-velocity offsets from a mean displacement (model.constant_velocity_steps), for
# the next run of pipelines/ablations/ngsim.yaml, asked on NGSIM val only (2026-12-25; test is
# not evaluated by this file).
#
# Why: every row of the ablation starts its forecast from the constant-velocity path of the
# last observed displacement (model.constant_velocity_offsets), and one new 10 Hz sample moves
# that path: on val, constant velocity itself moves by 0.211 m at s=1, as much as goal +
# refinement without consistency (0.211 m), and the temporal target asks for a 30 % cut. An ad
# hoc val probe of constant velocity alone (2026-12-24) from the mean of the last n
# displacements gave inconsistency 0.258 / 0.200 / 0.158 m and FDE 2.19 / 2.24 / 2.33 m at
# n = 1 / 2 / 5: a smoother start moves less at a small cost in accuracy.
#
# Variants, 3 seeds each (0-2), every val window, evaluated with --max-shift 1:
#   none     the ablation's own t3-goal-ref checkpoints (n = 1), as
#            pipelines/studies/tc-weight.yaml evaluates them (read with --with)
#   w1       the ablation's own t3-temporal checkpoints (Hungarian temporal consistency at
#            weight 1, n = 1), likewise
#   n5       none with model.constant_velocity_steps 5
#   w1-n5    w1 with model.constant_velocity_steps 5
# The trained variants are pipelines/studies/ngsim-e24-goal-ref.yaml with the offsets set (and
# loss.temporal for w1-n5); at n = 1 they equal the ablation's rows field by field
# (tests/test_study_configs.py).
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val):
#   the next ablation run sets model.constant_velocity_steps 5 for every row with the offsets
#   if n5 cuts the inconsistency at s=1 against none and is worse than none (higher with
#   p < 0.05) on none of minFDE1, minFDE6 and brier-minFDE6. Otherwise n = 1 stays. Read
#   beside it, not part of the rule: w1-n5 against n5 (the temporal target's cut) and against
#   w1.
# Run, then read (the first needs pipelines/studies/tc-weight.yaml's eval of none and w1):
#   teachers pipeline run pipelines/studies/cv-steps.yaml --jobs 2
#   python bench/summarize_study.py runs/study-cv-steps --val-only --baseline none \
#       --with runs/study-tc-weight:none --with runs/study-tc-weight:w1 \
#       --keep-if-cuts inconsistency_s1:min_fde_6
#   python bench/summarize_study.py runs/study-cv-steps --val-only --baseline n5 \
#       --variants n5,w1-n5
# (for these runs, docs/studies/cv-steps.md: n5 cut the inconsistency 0.211 -> 0.178 m,
# p = 0.037, worse at p < 0.05 on nothing, so the next ablation run takes n = 5)
# Cost: as tc-weight (462 s of training per run, one core each, 2 at a time), about 25 min of
# 2 cores for the 6 runs. Needs the finished `teachers ablate run pipelines/ablations/ngsim.yaml`
# under runs/ablate-ngsim.
name: cv-steps
workdir: runs/study-cv-steps
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: n5, temporal: "false"}, {variant: w1-n5, temporal: "true"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.constant_velocity_offsets=true",
                  --set, "model.constant_velocity_steps=5", --set, "loss.temporal={temporal}",
                  --seed, "{seed}", --train, "{data}/train-full", --val, "{data}/val-full",
                  --resume, --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{data}/val-full", --max-shift, "1", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
