# The weight of temporal consistency. Weight 1 cost 13% test minFDE6 in the 2026-12-16 study
# NGSIM study; the 2026-12-16 study ran it at 0.25 (chosen on val over 3 seeds), and at 5 seeds (2026-12-19)
# the rule in the notes of pipelines/ablations/ngsim.yaml picks weight 1, which the NGSIM study
# now uses.
# "w0" is goal + refinement (pipelines/studies/ngsim-goal-ref.yaml): seeds 0-2 are the NGSIM
# study's own "+ refinement" checkpoints (evaluated here again), seeds 3-4 are trained here.
# "w0.25" and "w1" train "+ temporal" (pipelines/studies/ngsim-temporal.yaml, whose weight is
# the study's) with loss.temporal_weight 0.25 and 1, all 5 seeds here. Checkpoints and the
# variant are chosen on val; test is read for the chosen one against w1.
#   teachers pipeline run pipelines/studies/temporal-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-temporal-weight --baseline w1 \
#       --keep-cut inconsistency_s1:w0:w1:0.5
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: temporal-weight
workdir: runs/study-temporal-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-temporal.yaml}
stages:
  - sweep: {seed: [0, 1, 2, 3, 4]}
    stages:
      - sweep: [{variant: w0.25, weight: "0.25"}, {variant: w1, weight: "1.0"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "loss.temporal_weight={weight}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume, --overwrite,
                  --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - sweep: {split: [val, test]}
            stages:
              - name: eval-{split}-{variant}-s{seed}
                run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                      --shards, "{data}/{split}-full", --max-shift, "1", --name,
                      "{variant}-s{seed}", --out, "{workdir}/eval/{split}/{variant}-s{seed}"]
                inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/{split}-full"]
                outputs: ["{workdir}/eval/{split}/{variant}-s{seed}"]
  - sweep: {seed: [0, 1, 2], split: [val, test]}
    stages:
      - name: eval-{split}-w0-s{seed}
        run: [evaluate, --checkpoint, "{ab}/runs/t3-goal-ref-s{seed}/best.pt", --shards,
              "{data}/{split}-full", --max-shift, "1", --name, "w0-s{seed}",
              --out, "{workdir}/eval/{split}/w0-s{seed}"]
        inputs: ["{ab}/runs/t3-goal-ref-s{seed}/best.pt", "{data}/{split}-full"]
        outputs: ["{workdir}/eval/{split}/w0-s{seed}"]
  - sweep: {seed: [3, 4]}
    stages:
      - name: train-w0-s{seed}
        run: [train, --config, "pipelines/studies/ngsim-goal-ref.yaml", --seed, "{seed}",
              --train, "{data}/train-full", --val, "{data}/val-full", --resume, --overwrite,
              --out, "{workdir}/runs/w0-s{seed}"]
        inputs: ["pipelines/studies/ngsim-goal-ref.yaml", "{data}/train-full",
                 "{data}/val-full"]
        outputs: ["{workdir}/runs/w0-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-w0-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/w0-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w0-s{seed}",
                  --out, "{workdir}/eval/{split}/w0-s{seed}"]
            inputs: ["{workdir}/runs/w0-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w0-s{seed}"]
