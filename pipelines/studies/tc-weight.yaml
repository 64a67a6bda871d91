# The temporal-consistency weight above 1, for the next run of pipelines/ablations/ngsim.yaml,
# asked on NGSIM val only (2026-12-24; test is not evaluated by this file).
#
# Why: on val (docs/studies/tc-variants.md) Hungarian matching at weight 1 cut the
# inconsistency at s=1 by 16 % against goal + refinement without it; the issue asks for 30 %
# with minFDE6 no worse. Weights 0.25 and 1 were tried (pipelines/studies/temporal-weight.yaml,
# tc-variants.yaml), none above 1.
#
# Variants, 3 seeds each (0-2), every val window, evaluated with --max-shift 1:
#   none   the ablation's own t3-goal-ref checkpoints ("+ refinement", no temporal
#          consistency), evaluated here
#   w1     the ablation's own t3-temporal checkpoints ("+ temporal": Hungarian matching at
#          weight 1, today's setting), evaluated here
#   w2     w1 at loss.temporal_weight 2
#   w4     w1 at loss.temporal_weight 4
# The trained variants are pipelines/studies/ngsim-e24-goal-ref.yaml with loss.temporal and the
# constant-velocity offsets set; at weight 1 that equals the ablation's t3-temporal row field
# by field (tests/test_study_configs.py).
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val):
#   the next ablation run replaces weight 1 by a weight W in {2, 4} if W cuts the inconsistency
#   at s=1 against w1 and its minFDE6 is higher neither than w1's nor than none's; of those,
#   the lowest mean brier-minFDE6. Otherwise weight 1 stays. Whether a W cuts the inconsistency
#   against none by 30 % is read beside it, not part of the rule.
# Run, then read:
#   teachers pipeline run pipelines/studies/tc-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-tc-weight --val-only --baseline w1 \
#       --keep-if-cuts inconsistency_s1:min_fde_6
#   python bench/summarize_study.py runs/study-tc-weight --val-only --baseline none
# Cost, measured from the ablation's runs (ablate-timing.json, one core each, 2 at a time):
# 462 s of training for t3-temporal-s0, so about 25 min of 2 cores for the 6 runs.
# Needs the finished `teachers ablate run pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: tc-weight
workdir: runs/study-tc-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: w2, weight: "2.0"}, {variant: w4, weight: "4.0"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.constant_velocity_offsets=true",
                  --set, "loss.temporal=true", --set, "loss.temporal_weight={weight}",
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
      - sweep: [{variant: none, row: t3-goal-ref}, {variant: w1, row: t3-temporal}]
        stages:
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/{row}-s{seed}/best.pt", --shards,
                  "{data}/val-full", --max-shift, "1", --name, "{variant}-s{seed}", --out,
                  "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{ab}/runs/{row}-s{seed}/best.pt", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
