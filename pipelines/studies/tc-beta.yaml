# The shape of the temporal-consistency loss, for the next run of
# pipelines/ablations/ngsim.yaml, asked on NGSIM val only (2026-12-24; test is not evaluated
# by this file).
#
# Why: the loss is smooth L1 with its transition at 1 m (loss.temporal_beta_m), quadratic below
# it, while the val inconsistency it should cut is about 0.2 m (docs/studies/tc-weight.md): at
# 0.2 m the quadratic part pulls a fifth as hard as the linear one, and the pull vanishes with
# the gap. Raising the weight to 2 or 4 did not cut the inconsistency further and cost minFDE6
# (docs/studies/tc-weight.md). At 0.1 m the loss is linear over almost every gap, the shape of
# the metric (the mean L2 distance of the paired waypoints).
#
# Variants, 3 seeds each (0-2), every val window, evaluated with --max-shift 1:
#   none          the ablation's own t3-goal-ref checkpoints (no temporal consistency)
#   w1            the ablation's own t3-temporal checkpoints (Hungarian, weight 1, beta 1 m)
#   b0.1          w1 at loss.temporal_beta_m 0.1
#   b0.1-w0.25    b0.1 at loss.temporal_weight 0.25 (the linear loss pulls harder, and a
#                 stronger pull cost minFDE6 in tc-weight)
# The trained variants are pipelines/studies/ngsim-e24-goal-ref.yaml with loss.temporal and the
# constant-velocity offsets set; at weight 1 and beta 1 that equals the ablation's t3-temporal
# row field by field (tests/test_study_configs.py).
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val):
#   the next ablation run replaces beta 1 m at weight 1 by a variant V in {b0.1, b0.1-w0.25} if
#   V cuts the inconsistency at s=1 against w1 and its minFDE6 is higher neither than w1's nor
#   than none's; of those, the lowest mean brier-minFDE6. Otherwise w1 stays. Whether a V cuts
#   the inconsistency against none by 30 % is read beside it, not part of the rule.
# Run, then read:
#   teachers pipeline run pipelines/studies/tc-beta.yaml --jobs 2
#   python bench/summarize_study.py runs/study-tc-beta --val-only --baseline w1 \
#       --keep-if-cuts inconsistency_s1:min_fde_6
#   python bench/summarize_study.py runs/study-tc-beta --val-only --baseline none
# Cost, measured by pipelines/studies/tc-weight.yaml (one core each, 2 at a time): 311-343 s
# of training per run, so about 17 min of 2 cores for the 6 runs.
# Needs the finished `teachers ablate run pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: tc-beta
workdir: runs/study-tc-beta
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: b0.1, weight: "1.0", beta: "0.1"},
                {variant: b0.1-w0.25, weight: "0.25", beta: "0.1"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.constant_velocity_offsets=true",
                  --set, "loss.temporal=true", --set, "loss.temporal_weight={weight}",
                  --set, "loss.temporal_beta_m={beta}",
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
