# Which student recipe makes the demo's student better than its members? On the demo's val
# traffic only (the demo's test traffic is read by `make demo` alone). The demo's student
# (pipelines/train/student.yaml, teacher weight 1) is within noise of its best member on
# val (+0.005 m minFDE6, p = 0.88, README); the teacher confidences c_j of a scenario sum
# to 1, so at weight 1 the J teachers together weigh as much as the ground truth, each about
# 1/J of it. "w3" and "w6" raise
# `loss.teacher_weight`; "cls" puts the teachers into the classification term too (the
# paper's loop over all J + 1 targets); "hung" assigns the teachers of a window one-to-one
# to the modes (`loss.teacher_assignment: hungarian`) instead of each to its nearest, and
# "hung-cls" does both.
# Every variant sets its assignment, as student.yaml has hungarian since this study.
# "member" is the same model without teachers: the demo's 3 members (seeds 0, 1, 2,
# lr 0.002), evaluated here again. 3 seeds each.
# Rule (written before the hung-cls runs finished): the demo's student takes, of the variants
# that beat w1 (today's recipe) on val with Welch p < 0.05 on minFDE6 or brier-minFDE6 and
# are worse (p < 0.05) on neither, the one of lowest mean val brier-minFDE6; none: w1 stays.
# The rule picked hung. Second round (written before its runs): the scores are less sure
# with hung (brier-minFDE6 - minFDE6 0.488 against 0.347), so "hung-t0.5" and "hung-t2.0"
# change the softmin temperature of the score targets (loss.cls_temperature_m, 1 m in
# student.yaml); the same rule against hung picks among them, or keeps hung. Third round
# (written before its runs; the second kept hung): "hung-conf" also trains the scores towards
# the teachers' own confidences on their assigned modes (loss.teacher_conf_scores), by the
# same rule against hung. Fourth round (written before its runs; the third kept hung), for
# the scores, which are what keeps brier-minFDE6 from beating the members: the kinematic
# prior's scale at 1 and 4 m ("hung-k1.0", "hung-k4.0"; 2 m in member.yaml) and a learned
# bias per mode slot ("hung-mp", model.mode_prior). Rule: of those that cut brier-minFDE6
# against hung on val (Welch p < 0.05) without costing minFDE6, the lowest mean
# brier-minFDE6; none: hung stays.
#   teachers pipeline run pipelines/demo.yaml            # the members and teacher targets
#   teachers pipeline run pipelines/studies/demo-student.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-student --baseline w1 --val-only \
#       --variants w1,w3,w6,cls,hung,hung-cls,member --keep-if-cuts min_fde_6:brier_min_fde_6
#   python bench/summarize_study.py runs/study-demo-student --baseline hung --val-only \
#       --variants hung,hung-t0.5,hung-t2.0,hung-conf --keep-if-cuts min_fde_6:brier_min_fde_6
#   python bench/summarize_study.py runs/study-demo-student --baseline hung --val-only \
#       --variants hung,hung-k1.0,hung-k4.0,hung-mp --keep-if-cuts brier_min_fde_6:min_fde_6
# (the rule above, for these runs: no variant cut brier-minFDE6 with p < 0.05)
# Fifth round (written 2026-12-24 before its runs; the fourth kept hung): the student's modes
# spread less than its teachers' (val mode spread 5.8 m against the members' 8.7-12.2 m),
# and the teachers' confidences sum to 1, so a far-out teacher of low confidence barely pulls
# its assigned mode. "hung-w3" and "hung-w6" raise loss.teacher_weight under the one-to-one
# assignment (rounds 1's w3 and w6 used the paper's). Rule: that of the first three rounds,
# against hung.
#   python bench/summarize_study.py runs/study-demo-student --baseline hung --val-only \
#       --variants hung,hung-w3,hung-w6 --keep-if-cuts min_fde_6:brier_min_fde_6
# (for these runs: no variant beat hung; weight 3 and 6 were 0.03-0.05 worse on both, within
# noise, and the mode spread did not move: 5.8-5.9 m)
name: demo-student
workdir: runs/study-demo-student
vars: {demo: runs/demo, base: pipelines/train/student.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: {w: ["1", "3", "6"]}
        stages:
          - name: train-w{w}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_weight={w}", --set,
                  "loss.teacher_assignment=wta", --set,
                  num_threads=1, --seed, "{seed}", --train, "{demo}/data/train",
                  --val, "{demo}/data/val",
                  --targets, "{demo}/targets/train", --resume, --overwrite,
                  --out, "{workdir}/runs/w{w}-s{seed}"]
            inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
            outputs: ["{workdir}/runs/w{w}-s{seed}"]
          - name: eval-val-w{w}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/w{w}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "w{w}-s{seed}",
                  --out, "{workdir}/eval/val/w{w}-s{seed}"]
            inputs: ["{workdir}/runs/w{w}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/w{w}-s{seed}"]
      - name: train-cls-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_cls=true", --set,
              "loss.teacher_assignment=wta", --set, num_threads=1,
              --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/cls-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/cls-s{seed}"]
      - name: eval-val-cls-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/cls-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "cls-s{seed}",
              --out, "{workdir}/eval/val/cls-s{seed}"]
        inputs: ["{workdir}/runs/cls-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/cls-s{seed}"]
      - name: train-hung-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian", --set,
              num_threads=1, --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/hung-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/hung-s{seed}"]
      - name: eval-val-hung-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/hung-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-s{seed}",
              --out, "{workdir}/eval/val/hung-s{seed}"]
        inputs: ["{workdir}/runs/hung-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/hung-s{seed}"]
      - name: train-hung-cls-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian", --set,
              "loss.teacher_cls=true", --set,
              num_threads=1, --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/hung-cls-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/hung-cls-s{seed}"]
      - name: eval-val-hung-cls-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/hung-cls-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-cls-s{seed}",
              --out, "{workdir}/eval/val/hung-cls-s{seed}"]
        inputs: ["{workdir}/runs/hung-cls-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/hung-cls-s{seed}"]
      - sweep: {t: ["0.5", "2.0"]}
        stages:
          - name: train-hung-t{t}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian",
                  --set, "loss.cls_temperature_m={t}", --set, num_threads=1, --seed, "{seed}",
                  --train, "{demo}/data/train", --val, "{demo}/data/val",
                  --targets, "{demo}/targets/train", --resume, --overwrite,
                  --out, "{workdir}/runs/hung-t{t}-s{seed}"]
            inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
            outputs: ["{workdir}/runs/hung-t{t}-s{seed}"]
          - name: eval-val-hung-t{t}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/hung-t{t}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-t{t}-s{seed}",
                  --out, "{workdir}/eval/val/hung-t{t}-s{seed}"]
            inputs: ["{workdir}/runs/hung-t{t}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/hung-t{t}-s{seed}"]
      - name: train-hung-conf-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian", --set,
              "loss.teacher_conf_scores=true", --set, num_threads=1, --seed, "{seed}",
              --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/hung-conf-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/hung-conf-s{seed}"]
      - name: eval-val-hung-conf-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/hung-conf-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-conf-s{seed}",
              --out, "{workdir}/eval/val/hung-conf-s{seed}"]
        inputs: ["{workdir}/runs/hung-conf-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/hung-conf-s{seed}"]
      - sweep: {k: ["1.0", "4.0"]}
        stages:
          - name: train-hung-k{k}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian",
                  --set, "model.kinematic_prior_m={k}", --set, num_threads=1, --seed, "{seed}",
                  --train, "{demo}/data/train", --val, "{demo}/data/val",
                  --targets, "{demo}/targets/train", --resume, --overwrite,
                  --out, "{workdir}/runs/hung-k{k}-s{seed}"]
            inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
            outputs: ["{workdir}/runs/hung-k{k}-s{seed}"]
          - name: eval-val-hung-k{k}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/hung-k{k}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-k{k}-s{seed}",
                  --out, "{workdir}/eval/val/hung-k{k}-s{seed}"]
            inputs: ["{workdir}/runs/hung-k{k}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/hung-k{k}-s{seed}"]
      - name: train-hung-mp-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian", --set,
              "model.mode_prior=true", --set, num_threads=1, --seed, "{seed}",
              --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/hung-mp-s{seed}"]
        inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/hung-mp-s{seed}"]
      - name: eval-val-hung-mp-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/hung-mp-s{seed}/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-mp-s{seed}",
              --out, "{workdir}/eval/val/hung-mp-s{seed}"]
        inputs: ["{workdir}/runs/hung-mp-s{seed}", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/hung-mp-s{seed}"]
      - name: eval-val-member-s{seed}
        run: [evaluate, --checkpoint, "{demo}/ensemble/m0{seed}-seed{seed}-lr2e-03/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "member-s{seed}",
              --out, "{workdir}/eval/val/member-s{seed}"]
        inputs: ["{demo}/ensemble/m0{seed}-seed{seed}-lr2e-03/best.pt", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/member-s{seed}"]
      - sweep: {hw: ["3", "6"]}
        stages:
          - name: train-hung-w{hw}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian",
                  --set, "loss.teacher_weight={hw}", --set, num_threads=1, --seed, "{seed}",
                  --train, "{demo}/data/train", --val, "{demo}/data/val",
                  --targets, "{demo}/targets/train", --resume, --overwrite,
                  --out, "{workdir}/runs/hung-w{hw}-s{seed}"]
            inputs: ["{base}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
            outputs: ["{workdir}/runs/hung-w{hw}-s{seed}"]
          - name: eval-val-hung-w{hw}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/hung-w{hw}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "hung-w{hw}-s{seed}",
                  --out, "{workdir}/eval/val/hung-w{hw}-s{seed}"]
            inputs: ["{workdir}/runs/hung-w{hw}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/hung-w{hw}-s{seed}"]
