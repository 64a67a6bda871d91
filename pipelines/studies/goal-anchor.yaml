# Do the MISC modes spread across the heading when each trajectory must end on its goal?
# On NGSIM val (2026-12-24, mlp-h128-e24-s0 of pipelines/studies/model-config.yaml, best.pt,
# every val window) the goal head's six goals end 0.04-10.7 m from the focal heading on average,
# but the completion's trajectories all within 0.06-0.10 m of it, and the refined ones within
# 0.15-0.16 m; the ground truth ends 0.57 m off it on average, over 1 m in 17 % of the windows.
# The goal loss and the trajectory loss pick their winners apart, so nothing makes mode k's
# trajectory follow mode k's goal. model.goal_anchored_completion=true makes it end there by
# construction (teachers/models/heads.py, goal_anchored_path), so the trajectory loss also
# moves the goal.
# One row, against mlp-h64-e24 of the model-config study (the same command without the option;
# the same data, seeds 0-2, 24 epochs; its best.pt re-evaluated with this study's code gives the
# same val metrics.json but for the checkpoint path). Val only, 3 seeds.
# Rule (stated before any run): the option becomes part of the chosen configuration if, on val,
# brier-minFDE6 is lower (Welch p < 0.05), or within noise while the lateral mode spread
# (mode_spread_lateral_m) is higher (p < 0.05) and minFDE6 is not higher (p < 0.05).
#   teachers pipeline run pipelines/studies/goal-anchor.yaml --jobs 2
# Cost, an ESTIMATE: 3 runs like mlp-h64-e24's (580-1,070 s of training each on 2 shared cores,
# their timing.csv), so 0.5-1 h of one core.
name: goal-anchor
workdir: runs/study-goal-anchor
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-goal-ref.yaml,
       epochs: "24"}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: mlp-h64-anchored-e24, hidden: "64"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.backbone=mlp", --set,
                  "model.motion_input=velocity", --set, "model.hidden_dim={hidden}", --set,
                  "model.goal_anchored_completion=true", --epochs, "{epochs}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume,
                  --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{data}/val-full", --max-shift, "0", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
