# The "TTC alone" row of pipelines/ablations/ngsim.yaml as one TrainConfig, at that study's
# settings since 2026-12-24 (its `base` plus the row's switches): the MISC heads on the MLP
# backbone with velocity inputs, hidden 64, the completion ending on its goal, joint scorer
# with the constant-velocity prior at 2 m, cross-entropy to 1 m softmin targets, lr 0.001,
# 24 epochs, teacher targets (from --targets), no consistency. A run of it with seed s is the
# study's runs/ablate-ngsim/runs/t3-ttc-s<s> (same config.json but for the data paths).
device: cpu
num_threads: 1
select_metric: brier_min_fde_6
features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16, max_lanes: 48}
model: {backbone: mlp, motion_input: velocity, hidden_dim: 64, num_heads: 4, scorer: joint,
        kinematic_prior_m: 2.0, goal_anchored_completion: true, use_goal: true,
        use_refinement: true}
loss: {cls_loss: cross_entropy, cls_temperature_m: 1.0, temporal_weight: 1.0,
       matching: hungarian, teacher: true}
optim: {epochs: 24, batch_size: 32, lr: 0.001, warmup_epochs: 0.2}
augment: {enabled: true}
