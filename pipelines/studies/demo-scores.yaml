# Can the demo's student be surer of its right mode? On the demo's val traffic only (the
# demo's test traffic is read by `make demo` alone). The 48-epoch student (pipelines/demo.yaml,
# pipelines/train/student.yaml) beats its best member on minFDE6 but gives its best mode less
# probability: on val brier-minFDE6 - minFDE6 is 0.498 for the students of
# pipelines/studies/demo-epochs.yaml at 48 epochs against 0.359 for the best member (m01,
# docs/studies/demo-epochs.md), and in the 48-epoch demo's test table brier-minFDE6 was within
# noise of the best member's (README). Five rounds of pipelines/studies/demo-student.yaml changed
# the score targets (softmin temperature, the teachers' confidences, the teachers in the
# score loss), the kinematic prior and a per-slot bias; none cut brier-minFDE6. What they left
# alone is the weight of the score loss against the regression: "cw3" and "cw10" raise
# loss.cls_weight from 1 to 3 and 10. The students are trained as the demo trains its
# student (48 epochs, one-to-one teachers) on the targets of the 48-epoch members of
# pipelines/studies/demo-epochs.yaml, which are the demo's recipe; its "e48" students (seeds
# 0, 1, 2) are the baseline, read with --with. "member" is those 3 members on val again.
# Rule (written 2026-12-25, before these runs): of the variants that cut brier-minFDE6
# against e48 on val (Welch p < 0.05) without costing minFDE6 (not higher with p < 0.05),
# the one of lowest mean val brier-minFDE6 becomes the demo student's loss.cls_weight; none:
# 1 stays.
#   teachers pipeline run pipelines/demo.yaml                       # runs/demo: the data
#   teachers pipeline run pipelines/studies/demo-epochs.yaml --jobs 2   # e48 members, targets, students
#   teachers pipeline run pipelines/studies/demo-scores.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-scores --baseline e48 --val-only \
#       --with runs/study-demo-epochs:e48 --keep-if-cuts brier_min_fde_6:min_fde_6
# (for these runs, docs/studies/demo-scores.md: no variant cut brier-minFDE6, cw10 cost
# minFDE6, p = 0.006, and the brier margin stayed at 0.49 for every weight; weight 1 stays)
name: demo-scores
workdir: runs/study-demo-scores
vars: {demo: runs/demo, epochs: runs/study-demo-epochs, base: pipelines/train/student.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: {cw: ["3", "10"]}
        stages:
          - name: train-cw{cw}-s{seed}
            run: [train, --config, "{base}", --set, "optim.epochs=48", --set,
                  "loss.cls_weight={cw}", --set, num_threads=1, --seed, "{seed}",
                  --train, "{demo}/data/train", --val, "{demo}/data/val",
                  --targets, "{epochs}/targets-e48", --resume, --overwrite,
                  --out, "{workdir}/runs/cw{cw}-s{seed}"]
            inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{epochs}/targets-e48"]
            outputs: ["{workdir}/runs/cw{cw}-s{seed}"]
          - name: eval-val-cw{cw}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/cw{cw}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "cw{cw}-s{seed}",
                  --out, "{workdir}/eval/val/cw{cw}-s{seed}"]
            inputs: ["{workdir}/runs/cw{cw}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/cw{cw}-s{seed}"]
      - name: eval-val-member-s{seed}
        run: [evaluate, --checkpoint, "{epochs}/ensemble-e48/m0{seed}-seed{seed}-lr2e-03/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "member-s{seed}",
              --out, "{workdir}/eval/val/member-s{seed}"]
        inputs: ["{epochs}/ensemble-e48/m0{seed}-seed{seed}-lr2e-03/best.pt", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/member-s{seed}"]
