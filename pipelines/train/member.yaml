# An ensemble member / baseline: the MISC architecture (goal -> completion -> refinement)
# trained without consistency or teacher targets. Laptop-CPU sized.
features:
  history_steps: 20
  future_steps: 30
  shift_steps: 1
  max_agents: 16
  max_lanes: 48
model:
  backbone: tpcn
  hidden_dim: 64
optim:
  epochs: 3
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
