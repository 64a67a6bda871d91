# Does the demo gain from the constant-velocity offsets (model.constant_velocity_offsets)
# that NGSIM val chose (docs/studies/cv-offsets.md)? On the demo's val traffic only (its test
# traffic is read by `make demo` alone). The whole recipe is trained with the offsets: its 3
# members (seeds 0, 1, 2 at lr 0.002, 48 epochs, as pipelines/demo.yaml), their train-split
# predictions and J = 6 targets, and 3 students (seeds 0, 1, 2); the recipe without them is
# the 48-epoch variant of pipelines/studies/demo-epochs.yaml (the same commands but the option).
# Rule (written 2026-12-24, before these runs): the demo takes the offsets, in its members and
# its student, if its students' val minFDE6 or brier-minFDE6 is lower than e48's (Welch
# p < 0.05) and neither is higher (p < 0.05); otherwise the demo stays as it is.
#   teachers pipeline run pipelines/studies/demo-epochs.yaml --jobs 2      # e48, if not there
#   teachers pipeline run pipelines/studies/demo-cv-offsets.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-cv-offsets --baseline e48 --val-only \
#       --with runs/study-demo-epochs:e48
# For these runs (docs/studies/demo-cv-offsets.md) the rule keeps the demo as it is: student
# val minFDE6 0.549 ± 0.012 against 0.553 ± 0.007 (p = 0.65), brier-minFDE6 1.053 ± 0.017
# against 1.051 ± 0.003 (p = 0.86); the modes closer together (4.36 against 5.10 m, p = 0.002).
name: demo-cv-offsets
workdir: runs/study-demo-cv-offsets
vars: {demo: runs/demo, student: pipelines/train/student.yaml, member: pipelines/train/member.yaml,
       e: "48"}
stages:
  - name: members
    run: [ensemble-train, --config, "{member}", --members, "3", --seeds, "0,1,2,3,4",
          --lrs, "0.002", --train, "{demo}/data/train", --val, "{demo}/data/val",
          --out, "{workdir}/ensemble", --jobs, "2", --separate,
          --set, "optim.epochs={e}", --set, "model.constant_velocity_offsets=true"]
    inputs: ["{member}", "{demo}/data/train", "{demo}/data/val"]
    outputs: ["{workdir}/ensemble"]
  - name: predict
    run: [predict, --ensemble, "{workdir}/ensemble", --shards, "{demo}/data/train",
          --out, "{workdir}/predictions", --jobs, "2", --overwrite]
    inputs: ["{workdir}/ensemble", "{demo}/data/train"]
    outputs: ["{workdir}/predictions"]
  - name: cluster
    run: [cluster, --predictions, "{workdir}/predictions", --J, "6",
          --out, "{workdir}/targets", --overwrite]
    inputs: ["{workdir}/predictions"]
    outputs: ["{workdir}/targets"]
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-cv-s{seed}
        run: [train, --config, "{student}", --set, "optim.epochs={e}", --set,
              num_threads=1, --set, "model.constant_velocity_offsets=true", --seed, "{seed}",
              --train, "{demo}/data/train", --val, "{demo}/data/val", --targets,
              "{workdir}/targets", --resume, --overwrite, --out, "{workdir}/runs/cv-s{seed}"]
        inputs: ["{student}", "{demo}/data/train", "{demo}/data/val", "{workdir}/targets"]
        outputs: ["{workdir}/runs/cv-s{seed}"]
      - name: eval-val-cv-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/cv-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "cv-s{seed}",
              --out, "{workdir}/eval/val/cv-s{seed}"]
        inputs: ["{workdir}/runs/cv-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/cv-s{seed}"]
  - name: eval-val-members
    run: [evaluate, --ensemble, "{workdir}/ensemble", --shards, "{demo}/data/val",
          --max-shift, "1", --out, "{workdir}/eval/members"]
    inputs: ["{workdir}/ensemble", "{demo}/data/val"]
    outputs: ["{workdir}/eval/members"]
