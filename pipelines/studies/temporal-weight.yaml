# Issue 12: temporal consistency costs 13% minFDE6 on the NGSIM study at weight 1. Does a
# smaller weight keep most of its cut in temporal inconsistency at less cost?
# "w1" and "w0" are the NGSIM study's "+ temporal" and "+ refinement" rows themselves (their
# checkpoints, evaluated here again); "w0.25" trains "+ temporal" with loss.temporal_weight
# 0.25. 3 seeds each; checkpoints and the variant are chosen on val; test is read for the
# chosen one against w1.
#   teachers pipeline run pipelines/studies/temporal-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-temporal-weight --baseline w1
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: temporal-weight
workdir: runs/study-temporal-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-temporal.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-w0.25-s{seed}
        run: [train, --config, "{base}", --set, "loss.temporal_weight=0.25", --seed, "{seed}",
              --train, "{data}/train-full", --val, "{data}/val-full", --resume,
              --out, "{workdir}/runs/w0.25-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/w0.25-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-w1-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-temporal-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w1-s{seed}",
                  --out, "{workdir}/eval/{split}/w1-s{seed}"]
            inputs: ["{ab}/runs/t3-temporal-s{seed}/best.pt", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w1-s{seed}"]
          - name: eval-{split}-w0-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-goal-ref-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w0-s{seed}",
                  --out, "{workdir}/eval/{split}/w0-s{seed}"]
            inputs: ["{ab}/runs/t3-goal-ref-s{seed}/best.pt", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w0-s{seed}"]
          - name: eval-{split}-w0.25-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/w0.25-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w0.25-s{seed}",
                  --out, "{workdir}/eval/{split}/w0.25-s{seed}"]
            inputs: ["{workdir}/runs/w0.25-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w0.25-s{seed}"]
