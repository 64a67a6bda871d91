# A ramp of the temporal-consistency weight (loss.temporal_ramp_epochs), for the next run of
# pipelines/ablations/ngsim.yaml, asked on NGSIM val only (2026-12-25; test is not evaluated
# by this file).
#
# Why: a larger temporal weight did not cut the val inconsistency (pipelines/studies/
# tc-weight.yaml: weights 2 and 4 at 0.178-0.202 m against 0.178 at weight 1, and minFDE6
# worse). A diagnostic run of the ablation's "+ temporal" row, seed 0, at weights 1 and 4
# (2026-12-25, `teachers train --config <the row's resolved config> --set
# loss.temporal_weight=4`, evaluated with `teachers evaluate --max-shift 1` on every train and
# val window) shows why: weight 4 is less consistent than weight 1 on the training windows
# too (0.159 against 0.145 m; val 0.183 against 0.169), its training temporal loss ends higher
# (0.063 against 0.056) and it fits train worse (minFDE6 0.674 against 0.504). Its first epoch
# ended at a total loss of 18.2 against 5.1 (regression 4.13 against 1.75): at the first steps
# the term pulls forecasts that are still far from the data together, and the run does not
# recover in 24 epochs. Semi-supervised consistency training ramps such a weight up from 0
# (Laine and Aila 2017); this asks whether the ramp lets a larger weight cut more.
#
# Variants, 3 seeds each (0-2), every val window, evaluated with --max-shift 1; each is
# pipelines/studies/ngsim-e24-goal-ref.yaml with the constant-velocity offsets, which equals
# the ablation's row field by field (tests/test_study_configs.py):
#   none     "+ refinement" (no temporal consistency), the ablation's t3-goal-ref
#   w1       "+ temporal" (Hungarian matching at weight 1), the ablation's t3-temporal
#   w4-r6    w1 at loss.temporal_weight 4, the weight ramped from 0 over the first 6 of the
#            24 epochs (loss.temporal_ramp_epochs 6, a quarter of the schedule; no other
#            ramp is tried)
#
# Rule, stated before any run of this file (Welch two-sided p < 0.05 over the 3 seeds, val):
#   the next ablation run replaces weight 1 without a ramp by w4-r6 for every row with
#   temporal consistency if w4-r6 cuts the inconsistency at s=1 against w1 and its minFDE6 is
#   higher (p < 0.05) neither than w1's nor than none's. Otherwise weight 1 without a ramp
#   stays. Read beside it, not part of the rule: w4-r6's cut against none (the target is 30 %
#   with minFDE6 no worse) and its brier-minFDE6.
# Run, then read:
#   teachers pipeline run pipelines/studies/tc-ramp.yaml --jobs 2
#   python bench/summarize_study.py runs/study-tc-ramp --val-only --baseline w1 \
#       --keep-if-cuts inconsistency_s1:min_fde_6
#   python bench/summarize_study.py runs/study-tc-ramp --val-only --baseline none
# (for these runs, docs/studies/tc-ramp.md: w4-r6 did not cut the inconsistency against w1,
# 0.228 against 0.178 m, p = 0.28, and cost minFDE1, +0.285 m, p = 0.019, so weight 1 without
# a ramp stays)
# Cost: 9 runs of about 5.5 min each on one core (2026-12-25, 2 at a time), about 30 min of
# 2 cores. Needs the ablation's data under runs/ablate-ngsim/data (its data-import stages).
name: tc-ramp
workdir: runs/study-tc-ramp
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: none, temporal: "false", weight: "1.0", ramp: "0"},
                {variant: w1, temporal: "true", weight: "1.0", ramp: "0"},
                {variant: w4-r6, temporal: "true", weight: "4.0", ramp: "6"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.constant_velocity_offsets=true",
                  --set, "loss.temporal={temporal}", --set, "loss.temporal_weight={weight}",
                  --set, "loss.temporal_ramp_epochs={ramp}",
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
