# The "goal + refinement" row of pipelines/ablations/ngsim.yaml as one TrainConfig: VectorNet
# h32, joint scorer, cross-entropy scores, no consistency or teacher constraints, 10 epochs.
# The study that varies its softmin temperature is pipelines/studies/cls-temperature.yaml.
device: cpu
num_threads: 1
select_metric: brier_min_fde_6
features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16, max_lanes: 48}
model: {backbone: vectornet, hidden_dim: 32, num_heads: 4, scorer: joint, use_goal: true,
        use_refinement: true}
loss: {cls_loss: cross_entropy, cls_temperature_m: 5.0}
optim: {epochs: 10, batch_size: 32, lr: 0.002, warmup_epochs: 0.2}
augment: {enabled: true}
