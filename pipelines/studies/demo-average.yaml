# The demo's student from the mean of its last epochs' weights (`teachers average RUN --last K`,
# stochastic weight averaging without retraining) instead of its best epoch (best.pt), asked
# on the demo's val traffic only (2026-12-25; its test traffic is read by `make demo` alone).
#
# Why: a lead written down before (the notes of issue 26 on the NGSIM TTC targets: "less seed
# variance, e.g. weight averaging"), and it costs no training: every run keeps each epoch's
# checkpoint. The demo's student picks its best epoch in the last fifth of its 72 (61-70),
# where the cosine schedule's learning rate falls to 0.
#
# Variants, on the 3 students of the 5-point recipe that pipelines/train/student.yaml holds
# (runs/study-demo-lane-points/runs/p5-s<seed>, seeds 0-2, made by
# pipelines/studies/demo-lane-points.yaml), every val window, --max-shift 1:
#   best  best.pt, the epoch with the lowest val brier-minFDE6 (what the demo evaluates)
#   a3    the mean weights of epochs 70-72 (1-based) of 72
#   a6    of epochs 67-72
#   a12   of epochs 61-72
# best is chosen on these same val windows, so the comparison leans towards it.
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val): the demo's
# student is evaluated from the mean of its last K epochs if some aK has a lower val
# brier-minFDE6 than best with p < 0.05 and is higher than best with p < 0.05 on neither
# minFDE1 nor minFDE6; of those, the K with the lowest mean brier-minFDE6. Otherwise best.pt
# stays. Whatever the demo's test table then shows is reported as it is.
# Run (after pipelines/studies/demo-lane-points.yaml), then read:
#   teachers pipeline run pipelines/studies/demo-average.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-average --val-only --baseline best
# Cost: about 2 min on 2 cores.
name: demo-average
workdir: runs/study-demo-average
vars: {demo: runs/demo, runs: runs/study-demo-lane-points/runs}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: eval-val-best-s{seed}
        run: [evaluate, --checkpoint, "{runs}/p5-s{seed}/best.pt", --shards, "{demo}/data/val",
              --max-shift, "1", --name, "best-s{seed}", --out, "{workdir}/eval/val/best-s{seed}"]
        inputs: ["{runs}/p5-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/best-s{seed}"]
      - sweep: {K: [3, 6, 12]}
        stages:
          - name: average-a{K}-s{seed}
            run: [average, "{runs}/p5-s{seed}", --last, "{K}",
                  --out, "{workdir}/avg/a{K}-s{seed}.pt"]
            inputs: ["{runs}/p5-s{seed}"]
            outputs: ["{workdir}/avg/a{K}-s{seed}.pt"]
          - name: eval-val-a{K}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/avg/a{K}-s{seed}.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "a{K}-s{seed}",
                  --out, "{workdir}/eval/val/a{K}-s{seed}"]
            inputs: ["{workdir}/avg/a{K}-s{seed}.pt", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/a{K}-s{seed}"]
