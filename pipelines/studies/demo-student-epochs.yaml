# Does the demo's student gain from a longer schedule than its members? On the demo's val
# traffic only (its test traffic is read by `make demo` alone).
# Why: at 48 epochs the students of pipelines/studies/demo-epochs.yaml keep epochs 45-48 of 48
# (docs/studies/demo-epochs.md): the val curve has not flattened when the cosine schedule
# ends, and from 24 to 48 epochs the student's val brier-minFDE6 fell from 1.181 to 1.051.
# The members stay at 48 epochs (their targets are the demo's); only the student trains 72.
# "e72" trains the demo's student (one-to-one teachers) for 72 epochs on the targets of the
# 48-epoch members of pipelines/studies/demo-epochs.yaml; "e48" is that study's students on
# the same targets, read with --with.
# Rule (written 2026-12-25, before these runs): the demo's student trains 72 epochs if e72
# beats e48 on val (Welch p < 0.05) on minFDE6 or brier-minFDE6 and is worse (p < 0.05) on
# neither, and the demo still ends in under 10 minutes on 2 cores; else 48 stays.
#   teachers pipeline run pipelines/studies/demo-epochs.yaml --jobs 2   # e48 members, students
#   teachers pipeline run pipelines/studies/demo-student-epochs.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-student-epochs --baseline e48 --val-only \
#       --with runs/study-demo-epochs:e48 --keep-if-cuts min_fde_6:brier_min_fde_6
# (for these runs, docs/studies/demo-student-epochs.md: minFDE6 -0.040, p = 0.047;
# brier-minFDE6 -0.059, p = 0.012; the demo's student trains 72 epochs since)
name: demo-student-epochs
workdir: runs/study-demo-student-epochs
vars: {demo: runs/demo, epochs: runs/study-demo-epochs, base: pipelines/train/student.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-e72-s{seed}
        run: [train, --config, "{base}", --set, "optim.epochs=72", --set, num_threads=1,
              --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{epochs}/targets-e48", --resume, --overwrite,
              --out, "{workdir}/runs/e72-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{epochs}/targets-e48"]
        outputs: ["{workdir}/runs/e72-s{seed}"]
      - name: eval-val-e72-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/e72-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "e72-s{seed}",
              --out, "{workdir}/eval/val/e72-s{seed}"]
        inputs: ["{workdir}/runs/e72-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/e72-s{seed}"]
