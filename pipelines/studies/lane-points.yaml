# Points per lane piece (features.lane_points and model.lane_points, 10 until now) for the next
# run of pipelines/ablations/ngsim.yaml, asked on NGSIM val only (2026-12-25; test is not
# evaluated by this file).
#
# Why: the study's cost is the training step, and the MLP backbone's lane points are most of
# it: 48 lane pieces x 10 points against 16 agents x 20 steps per window, and NGSIM windows
# fill the 48 pieces (median 45 on train, 48 on val), so no batch can be cut shorter. Measured
# (bench/bench_step_profile.py --shards runs/ablate-ngsim/data/val-full --configs demo --steps
# 20 --rounds 3 --set model.constant_velocity_offsets=true --set model.scorer=joint, 1
# thread, 2026-12-25, one after the other): 780 samples/s at 10 points, 1238 at 5 points
# (1.59x), 1156 at 10 points and 24 pieces (1.48x). Five points keep every piece of lane
# within 60 m, at half the resolution along it.
#
# Variants, 3 seeds each (0-2), every val window, evaluated with --max-shift 1, both on the
# next run's base (pipelines/studies/ngsim-e24-goal-ref.yaml, goal + refinement, with
# model.constant_velocity_offsets, model.constant_velocity_steps 5 and select_from_fraction
# 0.5, as that run will set them; docs/studies/cv-steps.md, checkpoint-selection.md):
#   p10   lane points 10 (today's)
#   p5    lane points 5
#
# Rule, stated before any run (Welch two-sided p < 0.05 over the 3 seeds, val): the next
# ablation run sets features.lane_points and model.lane_points 5 if p5 is worse than p10
# (higher with p < 0.05) on none of minFDE1, minFDE6 and brier-minFDE6, its mean minFDE6 and
# brier-minFDE6 are at most 3 % above p10's, and its training samples/s (the runs'
# timing.csv) is at least 1.3x p10's. Otherwise 10 stays.
# Run, then read:
#   teachers pipeline run pipelines/studies/lane-points.yaml --jobs 2
#   python bench/summarize_study.py runs/study-lane-points --val-only --baseline p10
# (for these runs, docs/studies/lane-points.md: p5 worse on nothing, every mean lower, all
# within noise, 833 against 617 samples/s, so the next ablation run takes 5 points)
# Cost: on a machine where the demo took 1021 s, about 30 min of 2 cores for the 6 runs.
# Needs the study's data: the `teachers data import commonroad` of
# pipelines/ablations/ngsim.yaml (README) under runs/ablate-ngsim/data.
name: lane-points
workdir: runs/study-lane-points
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-e24-goal-ref.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: [{variant: p10, points: "10"}, {variant: p5, points: "5"}]
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.constant_velocity_offsets=true",
                  --set, "model.constant_velocity_steps=5", --set, "select_from_fraction=0.5",
                  --set, "features.lane_points={points}", --set, "model.lane_points={points}",
                  --seed, "{seed}", --train, "{data}/train-full", --val, "{data}/val-full",
                  --resume, --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{data}/val-full", --max-shift, "1", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
