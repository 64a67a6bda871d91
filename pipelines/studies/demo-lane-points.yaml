# Points per lane piece for the demo (features.lane_points and model.lane_points, 10 until
# now), asked on the demo's val traffic only (2026-12-25; its test traffic is read by
# `make demo` alone).
#
# Why: the demo is over its 10 minutes on slow machines (1021 s on 2026-12-25 at 01b0191,
# README "Measured here"), and it is compute-bound: the members' 144 epochs and the student's
# 72 are 84 % of its time. The MLP backbone's lane points are most of each step: 48 lane
# pieces x 10 points against 16 agents x 20 steps per window. Measured on the demo's train
# windows (bench/bench_step_profile.py --shards runs/demo/data/train --configs demo --steps 20
# --rounds 3 --top 0, 1 thread, 2026-12-25, two runs one after the other): 900 samples/s at
# 10 points, 1258 at 5 (1.40x). On NGSIM val 5 points were within noise of 10, every mean
# lower (docs/studies/lane-points.md); the demo's SUMO traffic is another question.
#
# Variants, the whole recipe of pipelines/demo.yaml on its data (runs/demo), val only:
#   p10   10 points: the demo's own members (runs/demo/ensemble, seeds 0-2 at lr 0.002, 48
#         epochs) and its J = 6 train targets; 3 students (seeds 0-2, 72 epochs) on them
#   p5    5 points: 3 members trained the same way at 5 points, their train predictions and
#         J = 6 targets, and 3 students (seeds 0-2, 72 epochs, 5 points) on them
# Students are evaluated as `p10-s<seed>` / `p5-s<seed>`, members as `mp10-s<seed>` /
# `mp5-s<seed>` (the member of that seed), every val window, --max-shift 1.
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val): the demo's
# member and student configs (pipelines/train/member.yaml, student.yaml) take 5 points if
#   - the p5 students are worse than p10's (higher with p < 0.05) on none of minFDE1, minFDE6
#     and brier-minFDE6, and their mean minFDE6 and brier-minFDE6 are at most 3 % above p10's;
#   - the p5 members are worse than p10's on none of minFDE6 and brier-minFDE6;
#   - the students' training samples/s (the runs' timing.csv) is at least 1.3x p10's.
# Otherwise 10 stays. Whatever the demo's test table then shows is reported as it is.
# Run (after `teachers pipeline run pipelines/demo.yaml`, which makes runs/demo), then read:
#   teachers pipeline run pipelines/studies/demo-lane-points.yaml --jobs 2
#   python bench/summarize_study.py runs/study-demo-lane-points --val-only --baseline p10 \
#       --variants p10,p5
#   python bench/summarize_study.py runs/study-demo-lane-points --val-only --baseline mp10 \
#       --variants mp10,mp5
# Cost: on a machine where the demo took about 1000 s, about 35 min of 2 cores.
name: demo-lane-points
workdir: runs/study-demo-lane-points
vars: {demo: runs/demo, student: pipelines/train/student.yaml, member: pipelines/train/member.yaml}
stages:
  - name: members-p5
    run: [ensemble-train, --config, "{member}", --members, "3", --seeds, "0,1,2,3,4",
          --lrs, "0.002", --train, "{demo}/data/train", --val, "{demo}/data/val",
          --out, "{workdir}/ensemble-p5", --jobs, "2", --separate,
          --set, "optim.epochs=48", --set, "features.lane_points=5",
          --set, "model.lane_points=5"]
    inputs: ["{member}", "{demo}/data/train", "{demo}/data/val"]
    outputs: ["{workdir}/ensemble-p5"]
  - name: predict-p5
    run: [predict, --ensemble, "{workdir}/ensemble-p5", --shards, "{demo}/data/train",
          --out, "{workdir}/predictions-p5", --jobs, "2", --overwrite]
    inputs: ["{workdir}/ensemble-p5", "{demo}/data/train"]
    outputs: ["{workdir}/predictions-p5"]
  - name: cluster-p5
    run: [cluster, --predictions, "{workdir}/predictions-p5", --J, "6",
          --out, "{workdir}/targets-p5", --overwrite]
    inputs: ["{workdir}/predictions-p5"]
    outputs: ["{workdir}/targets-p5"]
  - sweep: {seed: [0, 1, 2]}
    stages:
      # one group per variant (a sweep's values are not substituted again, so the paths
      # that name {demo} and {workdir} are written out)
      - name: train-p10-s{seed}
        run: [train, --config, "{student}", --set, "optim.epochs=72", --set, num_threads=1,
              --set, "features.lane_points=10", --set, "model.lane_points=10",
              --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{demo}/targets/train", --resume, --overwrite,
              --out, "{workdir}/runs/p10-s{seed}"]
        inputs: ["{student}", "{demo}/data/train", "{demo}/data/val", "{demo}/targets/train"]
        outputs: ["{workdir}/runs/p10-s{seed}"]
      - name: train-p5-s{seed}
        run: [train, --config, "{student}", --set, "optim.epochs=72", --set, num_threads=1,
              --set, "features.lane_points=5", --set, "model.lane_points=5",
              --seed, "{seed}", --train, "{demo}/data/train", --val, "{demo}/data/val",
              --targets, "{workdir}/targets-p5", --resume, --overwrite,
              --out, "{workdir}/runs/p5-s{seed}"]
        inputs: ["{student}", "{demo}/data/train", "{demo}/data/val", "{workdir}/targets-p5"]
        outputs: ["{workdir}/runs/p5-s{seed}"]
      - sweep: {variant: [p10, p5]}
        stages:
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{demo}/data/val", --max-shift, "1", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{demo}/data/val"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
      - name: eval-val-mp10-s{seed}
        run: [evaluate, --checkpoint, "{demo}/ensemble/m0{seed}-seed{seed}-lr2e-03/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "mp10-s{seed}",
              --out, "{workdir}/eval/val/mp10-s{seed}"]
        inputs: ["{demo}/ensemble", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/mp10-s{seed}"]
      - name: eval-val-mp5-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/ensemble-p5/m0{seed}-seed{seed}-lr2e-03/best.pt",
              --shards, "{demo}/data/val", --max-shift, "1", --name, "mp5-s{seed}",
              --out, "{workdir}/eval/val/mp5-s{seed}"]
        inputs: ["{workdir}/ensemble-p5", "{demo}/data/val"]
        outputs: ["{workdir}/eval/val/mp5-s{seed}"]
