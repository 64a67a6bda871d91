# Issue 12: temporal consistency at weight 1 cost 13% test minFDE6 in the stop-18 study, whose
# members were trained with it. A smaller weight keeps most of the cut in temporal
# inconsistency at less cost: 0.25 was chosen on val from that study's runs (the rule is in the
# notes of pipelines/ablations/ngsim.yaml) and the NGSIM study now uses it.
# This study re-measures the trade-off at today's settings: "w0" and "w0.25" are the NGSIM
# study's "+ refinement" and "+ temporal" rows themselves (their checkpoints, evaluated here
# again); "w1" trains "+ temporal" (pipelines/studies/ngsim-temporal.yaml) with
# loss.temporal_weight 1. 5 seeds each: seeds 0-2 of w0 and w0.25 are the study's checkpoints,
# seeds 3-4 of them are trained here from pipelines/studies/ngsim-{goal-ref,temporal}.yaml (the
# same rows). Checkpoints and the variant are chosen on val; test is read for the chosen one
# against w0.25. At 5 seeds (stop 20) the rule in the NGSIM study's notes picks w1 (see there).
#   teachers pipeline run pipelines/studies/temporal-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-temporal-weight --baseline w0.25
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: temporal-weight
workdir: runs/study-temporal-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-temporal.yaml}
stages:
  - sweep: {seed: [0, 1, 2, 3, 4]}
    stages:
      - name: train-w1-s{seed}
        run: [train, --config, "{base}", --set, "loss.temporal_weight=1.0", --seed, "{seed}",
              --train, "{data}/train-full", --val, "{data}/val-full", --resume,
              --out, "{workdir}/runs/w1-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/w1-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-w1-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/w1-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w1-s{seed}",
                  --out, "{workdir}/eval/{split}/w1-s{seed}"]
            inputs: ["{workdir}/runs/w1-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w1-s{seed}"]
  - sweep: {seed: [0, 1, 2], split: [val, test]}
    stages:
      - name: eval-{split}-w0-s{seed}
        run: [evaluate, --checkpoint, "{ab}/runs/t3-goal-ref-s{seed}/best.pt", --shards,
              "{data}/{split}-full", --max-shift, "1", --name, "w0-s{seed}",
              --out, "{workdir}/eval/{split}/w0-s{seed}"]
        inputs: ["{ab}/runs/t3-goal-ref-s{seed}/best.pt", "{data}/{split}-full"]
        outputs: ["{workdir}/eval/{split}/w0-s{seed}"]
      - name: eval-{split}-w0.25-s{seed}
        run: [evaluate, --checkpoint, "{ab}/runs/t3-temporal-s{seed}/best.pt", --shards,
              "{data}/{split}-full", --max-shift, "1", --name, "w0.25-s{seed}",
              --out, "{workdir}/eval/{split}/w0.25-s{seed}"]
        inputs: ["{ab}/runs/t3-temporal-s{seed}/best.pt", "{data}/{split}-full"]
        outputs: ["{workdir}/eval/{split}/w0.25-s{seed}"]
  # Seeds 3-4 of the study's own rows, trained here (the study has seeds 0-2).
  - sweep: [{seed: 3, variant: w0, row: goal-ref}, {seed: 4, variant: w0, row: goal-ref},
            {seed: 3, variant: w0.25, row: temporal}, {seed: 4, variant: w0.25, row: temporal}]
    stages:
      - name: train-{variant}-s{seed}
        run: [train, --config, "pipelines/studies/ngsim-{row}.yaml", --seed, "{seed}",
              --train, "{data}/train-full", --val, "{data}/val-full", --resume,
              --out, "{workdir}/runs/{variant}-s{seed}"]
        inputs: ["pipelines/studies/ngsim-{row}.yaml", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/{variant}-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/{split}/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/{variant}-s{seed}"]
