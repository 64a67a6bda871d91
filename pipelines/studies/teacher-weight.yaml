# How much weight should the teachers get? The paper sums the ground truth
# and the J teacher targets with weights 1 and c_j (teacher_weight 1); the BYO study
# (docs/BYO.md) found that weight 1 pulls a student towards teachers weaker than itself.
# "w1" is the NGSIM study's "TTC alone" row itself (its checkpoints, evaluated here again);
# "w0.5" and "w0.25" train the same config with `loss.teacher_weight` lowered. 3 seeds each.
# Checkpoints are chosen on val; the weight is chosen on val (summarize_study.py); test is read
# for the chosen one against w1.
#   teachers pipeline run pipelines/studies/teacher-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-teacher-weight --baseline w1
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: teacher-weight
workdir: runs/study-teacher-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-ttc.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: {weight: ["0.5", "0.25"]}
        stages:
          - name: train-w{weight}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_weight={weight}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --targets,
                  "{ab}/targets/train-N10-J6", --resume, --overwrite, --out,
                  "{workdir}/runs/w{weight}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full",
                     "{ab}/targets/train-N10-J6"]
            outputs: ["{workdir}/runs/w{weight}-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-w1-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-ttc-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "w1-s{seed}",
                  --out, "{workdir}/eval/{split}/w1-s{seed}"]
            inputs: ["{ab}/runs/t3-ttc-s{seed}/best.pt", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/w1-s{seed}"]
          - sweep: {weight: ["0.5", "0.25"]}
            stages:
              - name: eval-{split}-w{weight}-s{seed}
                run: [evaluate, --checkpoint, "{workdir}/runs/w{weight}-s{seed}/best.pt",
                      --shards, "{data}/{split}-full", --max-shift, "1", --name,
                      "w{weight}-s{seed}", --out, "{workdir}/eval/{split}/w{weight}-s{seed}"]
                inputs: ["{workdir}/runs/w{weight}-s{seed}", "{data}/{split}-full"]
                outputs: ["{workdir}/eval/{split}/w{weight}-s{seed}"]
