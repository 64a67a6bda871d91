# The student: full MISC = Dual Consistency Constraints + Teacher-Target Constraints.
features:
  history_steps: 20
  future_steps: 30
  shift_steps: 1
  max_agents: 16
  max_lanes: 48
model:
  backbone: tpcn
  hidden_dim: 64
loss:
  temporal: true
  matching: bidirectional
  similarity: fde
  spatial: true
  teacher: true
optim:
  epochs: 3
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
