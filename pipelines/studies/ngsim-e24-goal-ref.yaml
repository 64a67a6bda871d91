# The "+ refinement" row (t3-goal-ref) of pipelines/ablations/ngsim.yaml as one TrainConfig,
# at that study's settings since 2026-12-24: the MISC heads on the MLP backbone, velocity
# inputs, hidden 64, the completion ending on its goal, the joint scorer with the
# constant-velocity prior at 2 m, cross-entropy to 1 m softmin targets, no consistency or
# teacher constraints, 24 epochs at lr 0.001 (the unused temporal weight and matching are the
# study's, so the config equals the row's). The baseline row is this file with
# model.use_goal, model.use_refinement and model.goal_anchored_completion false
# (pipelines/studies/cv-offsets.yaml); tests/test_study_configs.py checks both against
# what teachers.ablate.plan builds from the study file.
device: cpu
num_threads: 1
select_metric: brier_min_fde_6
features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16, max_lanes: 48}
model: {backbone: mlp, motion_input: velocity, hidden_dim: 64, num_heads: 4, scorer: joint,
        kinematic_prior_m: 2.0, goal_anchored_completion: true, use_goal: true,
        use_refinement: true}
loss: {cls_loss: cross_entropy, cls_temperature_m: 1.0, temporal_weight: 1.0,
       matching: hungarian}
optim: {epochs: 24, batch_size: 32, lr: 0.001, warmup_epochs: 0.2}
augment: {enabled: true}
