# Temporal consistency that keeps the modes apart. Nearest-neighbour matching
# (forward, bidirectional) is many-to-one and is the only gradient the non-winning modes get;
# this study asks which matching, gradient direction and weight cut val inconsistency at s=1
# without costing minFDE6. Variants, 3 seeds each, all goal + refinement at the NGSIM study's
# settings (pipelines/studies/ngsim-temporal.yaml, VectorNet h32, 12 epochs):
#   none             goal + refinement, no temporal consistency: the baseline. Seeds 0-2 are the
#                    NGSIM study's own "+ refinement" checkpoints (t3-goal-ref), evaluated here.
#   bidir            today's temporal consistency (bidirectional, the shifted window is the
#                    target, weight 1): the NGSIM study's "+ temporal" checkpoints (t3-temporal).
#   winner           loss.matching winner: only the WTA winner's pair (teachers/losses/consistency.py)
#   hungarian        loss.matching hungarian: one-to-one
#   bidir-both       bidirectional with loss.temporal_stop_grad false: both windows learn
#   winner-w0.25     winner at loss.temporal_weight 0.25
#   hungarian-w0.25  hungarian at 0.25 (the two one-to-one-ish matchings both get the second
#                    weight, as which looks best is not known before the run)
# 15 training runs; the NGSIM study's t3-temporal runs took 310-408 s each on one core
# (runs/ablate-ngsim/runs/t3-temporal-s*/ablate-timing.json). Val and test are evaluated;
# the variant is kept on val by the rule "cuts inconsistency at s=1 against `none` (Welch
# p < 0.05) without costing minFDE6 (higher with p < 0.05)", the lowest val brier-minFDE6
# among those kept; test is read for the kept variant against `none` only:
#   teachers pipeline run pipelines/studies/tc-variants.yaml --jobs 2
#   python bench/summarize_study.py runs/study-tc-variants --baseline none \
#       --keep-if-cuts inconsistency_s1:min_fde_6
# (the summary prints val minFDE6, brier-minFDE6, MR6, inconsistency_s1 and mode_spread_m per
# variant, each variant's difference from `none` with its Welch p, and the kept variant).
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
# A smoke run (1 seed, 1 epoch, 300 train / 100 val windows) is the same file with the seed
# list cut to [0] and the limits as vars:
#   sed 's/seed: \[0, 1, 2\]/seed: [0]/' pipelines/studies/tc-variants.yaml > runs/tc-smoke.yaml
#   teachers pipeline run runs/tc-smoke.yaml --workdir runs/tc-smoke --var epochs=1 \
#       --var train_limit=300 --var val_limit=100 --var eval_limit=100
name: tc-variants
workdir: runs/study-tc-variants
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-temporal.yaml,
       epochs: "12", train_limit: "0", val_limit: "0", eval_limit: "0"}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: winner, matching: winner, weight: "1.0", stop_grad: "true"},
                {variant: hungarian, matching: hungarian, weight: "1.0", stop_grad: "true"},
                {variant: bidir-both, matching: bidirectional, weight: "1.0",
                 stop_grad: "false"},
                {variant: winner-w0.25, matching: winner, weight: "0.25", stop_grad: "true"},
                {variant: hungarian-w0.25, matching: hungarian, weight: "0.25",
                 stop_grad: "true"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "loss.matching={matching}", --set,
                  "loss.temporal_weight={weight}", --set, "loss.temporal_stop_grad={stop_grad}",
                  --set, "data.max_train_scenarios={train_limit}", --set,
                  "data.max_val_scenarios={val_limit}", --epochs, "{epochs}", --seed, "{seed}",
                  --train, "{data}/train-full", --val, "{data}/val-full", --resume,
                  --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - sweep: {split: [val, test]}
            stages:
              - name: eval-{split}-{variant}-s{seed}
                run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                      --shards, "{data}/{split}-full", --max-shift, "1", --limit,
                      "{eval_limit}", --name, "{variant}-s{seed}", --out,
                      "{workdir}/eval/{split}/{variant}-s{seed}"]
                inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/{split}-full"]
                outputs: ["{workdir}/eval/{split}/{variant}-s{seed}"]
      - sweep: [{variant: none, row: t3-goal-ref}, {variant: bidir, row: t3-temporal}]
        stages:
          - sweep: {split: [val, test]}
            stages:
              - name: eval-{split}-{variant}-s{seed}
                run: [evaluate, --checkpoint, "{ab}/runs/{row}-s{seed}/best.pt", --shards,
                      "{data}/{split}-full", --max-shift, "1", --limit, "{eval_limit}",
                      --name, "{variant}-s{seed}", --out,
                      "{workdir}/eval/{split}/{variant}-s{seed}"]
                inputs: ["{ab}/runs/{row}-s{seed}/best.pt", "{data}/{split}-full"]
                outputs: ["{workdir}/eval/{split}/{variant}-s{seed}"]
