# Does the teachers' classification term help the student?
# With `loss.teacher_cls` (the paper's loop over all J + 1 targets) the scores are also trained
# towards each teacher's softmin assignment, weighted by its confidence c_j; without it only the
# ground truth trains the scores and the teachers act on the regression alone.
# "cls" is the NGSIM study's "TTC alone" row itself (its checkpoints, evaluated here again);
# "nocls" trains the same config with the term off. 3 seeds each. Checkpoints are chosen on val;
# the variant is chosen on val (summarize_study.py); test is read for the chosen one against cls.
#   teachers pipeline run pipelines/studies/teacher-cls.yaml --jobs 2
#   python bench/summarize_study.py runs/study-teacher-cls --baseline cls
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: teacher-cls
workdir: runs/study-teacher-cls
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-ttc.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-nocls-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_cls=false", --seed, "{seed}",
              --train, "{data}/train-full", --val, "{data}/val-full", --targets,
              "{ab}/targets/train-N10-J6", --resume, --overwrite, --out, "{workdir}/runs/nocls-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full", "{ab}/targets/train-N10-J6"]
        outputs: ["{workdir}/runs/nocls-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-cls-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-ttc-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "cls-s{seed}",
                  --out, "{workdir}/eval/{split}/cls-s{seed}"]
            inputs: ["{ab}/runs/t3-ttc-s{seed}/best.pt", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/cls-s{seed}"]
          - name: eval-{split}-nocls-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/nocls-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "nocls-s{seed}",
                  --out, "{workdir}/eval/{split}/nocls-s{seed}"]
            inputs: ["{workdir}/runs/nocls-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/nocls-s{seed}"]
