# Does the demo's student gain from teachers made by endpoint NMS instead of k-means? On the
# demo's val traffic only (its test traffic is read by `make demo` alone).
# Why: the demo's student beats its best member on minFDE6 but not on brier-minFDE6, and its
# scores are less sure (brier-minFDE6 - minFDE6 0.497 on val against the best member's 0.353)
# while its modes end closer together (5.1 m against the members' 9.1 m); no change of the
# score loss moved that margin (pipelines/studies/demo-student.yaml, demo-scores.yaml).
# k-means targets are means of member trajectories; NMS keeps actual member modes at least
# 2.5 m apart at their ends (`teachers cluster --method nms`, MTR's ensembling, each target's
# confidence the summed weight of the modes it suppressed), so its teachers may spread the
# student's modes as the members spread theirs.
# "nms" trains the demo's student (48 epochs, one-to-one teachers) on NMS targets of the
# 48-epoch members of pipelines/studies/demo-epochs.yaml (the demo's recipe); "e48" is that
# study's students on the k-means targets of the same members, read with --with. The two target
# sets on the val predictions of the same members are evaluated as predictions beside them
# (eval/targets-val, not part of the rule).
# Rule (written 2026-12-25, before these runs): the demo's teachers become NMS if "nms" cuts
# brier-minFDE6 against e48 on val (Welch p < 0.05) without costing minFDE6 (not higher with
# p < 0.05); else k-means stays.
#   teachers pipeline run pipelines/studies/demo-epochs.yaml --jobs 2   # e48 members, students
#   teachers pipeline run pipelines/studies/demo-nms.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-nms --baseline e48 --val-only \
#       --with runs/study-demo-epochs:e48 --keep-if-cuts brier_min_fde_6:min_fde_6
# (for these runs, docs/studies/demo-nms.md: brier-minFDE6 -0.006, p = 0.63; minFDE6 +0.088,
# p = 0.011; the margin 0.403 against 0.497: k-means stays)
name: demo-nms
workdir: runs/study-demo-nms
vars: {demo: runs/demo, epochs: runs/study-demo-epochs, base: pipelines/train/student.yaml}
stages:
  - name: cluster-nms
    run: [cluster, --predictions, "{epochs}/predictions-e48", --J, "6", --method, nms,
          --out, "{workdir}/targets-nms", --overwrite]
    inputs: ["{epochs}/predictions-e48"]
    outputs: ["{workdir}/targets-nms"]
  - name: predict-val
    run: [predict, --ensemble, "{epochs}/ensemble-e48", --shards, "{demo}/data/val",
          --out, "{workdir}/predictions-val", --jobs, "2", --overwrite]
    inputs: ["{epochs}/ensemble-e48", "{demo}/data/val"]
    outputs: ["{workdir}/predictions-val"]
  - sweep: {method: [kmeans, nms]}
    stages:
      - name: cluster-val-{method}
        run: [cluster, --predictions, "{workdir}/predictions-val", --J, "6", --method,
              "{method}", --out, "{workdir}/targets-val-{method}", --overwrite]
        inputs: ["{workdir}/predictions-val"]
        outputs: ["{workdir}/targets-val-{method}"]
  - name: eval-targets-val
    run: [evaluate, --targets, "{workdir}/targets-val-kmeans", --targets,
          "{workdir}/targets-val-nms", --shards, "{demo}/data/val",
          --out, "{workdir}/eval/targets-val"]
    inputs: ["{workdir}/targets-val-kmeans", "{workdir}/targets-val-nms", "{demo}/data/val"]
    outputs: ["{workdir}/eval/targets-val"]
  - sweep: {seed: [0, 1, 2]}
    stages:
      - name: train-nms-s{seed}
        run: [train, --config, "{base}", --set, "optim.epochs=48", --set, num_threads=1,
              --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{workdir}/targets-nms", --resume, --overwrite,
              --out, "{workdir}/runs/nms-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{workdir}/targets-nms"]
        outputs: ["{workdir}/runs/nms-s{seed}"]
      - name: eval-val-nms-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/nms-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "nms-s{seed}",
              --out, "{workdir}/eval/val/nms-s{seed}"]
        inputs: ["{workdir}/runs/nms-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/nms-s{seed}"]
