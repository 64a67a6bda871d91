# Does the demo train long enough? On the demo's val traffic only (its test traffic is read by
# `make demo` alone). At 24 epochs every member and every student of
# pipelines/studies/demo-student.yaml picks its epoch 23 or 24 of 24 (the val curve has not
# flattened; the forecaster issue asks for the chosen epoch outside the last fifth). Here the
# whole recipe is trained at 36 and 48 epochs: its 3 members (seeds 0, 1, 2 at lr 0.002, as
# pipelines/demo.yaml), their train-split predictions and J = 6 targets, and 3 students
# (seeds 0, 1, 2) on those targets; 24 epochs is the demo's own run (runs/demo), whose 3
# students are the demo-student study's "hung" runs.
# Rule (written 2026-12-24, before these runs): the demo takes the epochs of lowest mean
# student val brier-minFDE6 among those whose students beat 24 epochs' on val (Welch p < 0.05)
# on minFDE6 or brier-minFDE6 and are worse (p < 0.05) on neither; none: 24 stays.
#   teachers pipeline run pipelines/demo.yaml                  # runs/demo: 24 epochs
#   teachers pipeline run pipelines/studies/demo-student.yaml --jobs 2   # its "hung" students
#   teachers pipeline run pipelines/studies/demo-epochs.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-epochs --baseline hung --val-only \
#       --with runs/study-demo-student:hung --keep-if-cuts min_fde_6:brier_min_fde_6
# ("hung" is 24 epochs.) For these runs (docs/studies/demo-epochs.md) the rule picked 48:
# student val minFDE6 0.553 ± 0.007 against 0.693 ± 0.024 at 24 (p = 0.006), brier-minFDE6
# 1.051 ± 0.003 against 1.181 ± 0.026 (p = 0.012); 36 was between (0.631, 1.125). The best
# epochs still lie in the last fifth (45-48 of 48): under the cosine schedule the learning
# rate falls to 0 at the last epoch, so the last epochs are the best ones by construction.
name: demo-epochs
workdir: runs/study-demo-epochs
vars: {demo: runs/demo, student: pipelines/train/student.yaml, member: pipelines/train/member.yaml}
stages:
  - sweep: {e: ["36", "48"]}
    stages:
      - name: members-e{e}
        run: [ensemble-train, --config, "{member}", --members, "3", --seeds, "0,1,2,3,4",
              --lrs, "0.002", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --out, "{workdir}/ensemble-e{e}", --jobs, "2", --separate,
              --set, "optim.epochs={e}"]
        inputs: ["{member}", "{demo}/data/train", "{demo}/data/val"]
        outputs: ["{workdir}/ensemble-e{e}"]
      - name: predict-e{e}
        run: [predict, --ensemble, "{workdir}/ensemble-e{e}", --shards, "{demo}/data/train",
              --out, "{workdir}/predictions-e{e}", --jobs, "2", --overwrite]
        inputs: ["{workdir}/ensemble-e{e}", "{demo}/data/train"]
        outputs: ["{workdir}/predictions-e{e}"]
      - name: cluster-e{e}
        run: [cluster, --predictions, "{workdir}/predictions-e{e}", --J, "6",
              --out, "{workdir}/targets-e{e}", --overwrite]
        inputs: ["{workdir}/predictions-e{e}"]
        outputs: ["{workdir}/targets-e{e}"]
      - sweep: {seed: [0, 1, 2]}
        stages:
          - name: train-e{e}-s{seed}
            run: [train, --config, "{student}", --set, "optim.epochs={e}", --set,
                  num_threads=1, --seed, "{seed}", --train, "{demo}/data/train",
                  --val, "{demo}/data/val", --targets, "{workdir}/targets-e{e}", --resume,
                  --overwrite, --out, "{workdir}/runs/e{e}-s{seed}"]
            inputs: ["{student}", "{demo}/data/train", "{demo}/data/val",
                     "{workdir}/targets-e{e}"]
            outputs: ["{workdir}/runs/e{e}-s{seed}"]
          - name: eval-val-e{e}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/e{e}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "e{e}-s{seed}",
                  --out, "{workdir}/eval/val/e{e}-s{seed}"]
            inputs: ["{workdir}/runs/e{e}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/e{e}-s{seed}"]
      - name: eval-val-members-e{e}
        run: [evaluate, --ensemble, "{workdir}/ensemble-e{e}", --shards, "{demo}/data/val",
              --max-shift, "1", --out, "{workdir}/eval/members/e{e}"]
        inputs: ["{workdir}/ensemble-e{e}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/members/e{e}"]
