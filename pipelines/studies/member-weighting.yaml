# Does weighting the k-means by the members' scores help the student?
# "scores" is the NGSIM study's "TTC alone" row itself (targets weighted by member scores, the
# paper's; its checkpoints, evaluated here again); "uniform" re-clusters the same train
# predictions with every trajectory weighted equally (`teachers cluster --weighting uniform`:
# a target's confidence is then the share of trajectories it gathers) and trains the same
# config on those targets. 3 seeds each; checkpoints and the variant are chosen on val; test is
# read for the chosen one against scores.
#   teachers pipeline run pipelines/studies/member-weighting.yaml --jobs 2
#   python bench/summarize_study.py runs/study-member-weighting --baseline scores
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: member-weighting
workdir: runs/study-member-weighting
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-ttc.yaml}
stages:
  - name: cluster-uniform
    run: [cluster, --predictions, "{ab}/predictions/train", --J, "6", --restarts, "10",
          --weighting, uniform, --overwrite, --out, "{workdir}/targets/train-N10-J6-uniform"]
    inputs: ["{ab}/predictions/train"]
    outputs: ["{workdir}/targets/train-N10-J6-uniform"]
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-uniform-s{seed}
        run: [train, --config, "{base}", --seed, "{seed}", --train, "{data}/train-full",
              --val, "{data}/val-full", --targets, "{workdir}/targets/train-N10-J6-uniform",
              --resume, --overwrite, --out, "{workdir}/runs/uniform-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full",
                 "{workdir}/targets/train-N10-J6-uniform"]
        outputs: ["{workdir}/runs/uniform-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-scores-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-ttc-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "scores-s{seed}",
                  --out, "{workdir}/eval/{split}/scores-s{seed}"]
            inputs: ["{ab}/runs/t3-ttc-s{seed}/best.pt", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/scores-s{seed}"]
          - name: eval-{split}-uniform-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/uniform-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "uniform-s{seed}",
                  --out, "{workdir}/eval/{split}/uniform-s{seed}"]
            inputs: ["{workdir}/runs/uniform-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/uniform-s{seed}"]
