# Issue 12: temporal consistency at weight 1 cost 13% test minFDE6 in the stop-18 study, whose
# members were trained with it. A smaller weight keeps most of the cut in temporal
# inconsistency at less cost: 0.25 was chosen on val from that study's runs (the rule is in the
# notes of pipelines/ablations/ngsim.yaml) and the NGSIM study now uses it.
# This study re-measures the trade-off at today's settings: "w0" and "w0.25" are the NGSIM
# study's "+ refinement" and "+ temporal" rows themselves (their checkpoints, evaluated here
# again); "w1" trains "+ temporal" (pipelines/studies/ngsim-temporal.yaml) with
# loss.temporal_weight 1. 3 seeds each; checkpoints and the variant are chosen on val; test is
# read for the chosen one against w0.25.
#   teachers pipeline run pipelines/studies/temporal-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-temporal-weight --baseline w0.25
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: temporal-weight
workdir: runs/study-temporal-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-temporal.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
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
