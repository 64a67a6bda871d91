# The "TTC alone" row of pipelines/ablations/ngsim.yaml (goal + refinement + teacher targets of
# all 10 members at J=6, no consistency) as one TrainConfig, at that study's settings:
# VectorNet h32, joint scorer with the constant-velocity prior at 2 m, cross-entropy to 1 m
# softmin targets, 12 epochs (temporal_weight unused: 0.25 is the 2026-12-16 study study's value, kept
# so that the runs built on this file stay valid; the NGSIM study now has 1.0, which changes
# nothing without temporal consistency). The targets come from --targets.
device: cpu
num_threads: 1
select_metric: brier_min_fde_6
features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16, max_lanes: 48}
model: {backbone: vectornet, hidden_dim: 32, num_heads: 4, scorer: joint, use_goal: true,
        use_refinement: true, kinematic_prior_m: 2.0}
loss: {cls_loss: cross_entropy, cls_temperature_m: 1.0, teacher: true, temporal_weight: 0.25}
optim: {epochs: 12, batch_size: 32, lr: 0.002, warmup_epochs: 0.2}
augment: {enabled: true}
