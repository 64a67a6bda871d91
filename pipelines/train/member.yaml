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
# cross_entropy instead of the paper's Huber on probabilities (the code default): on the
# demo's data (3 members, 4 epochs, same seeds) val minFDE1 5.95 m vs 8.17 m, minFDE6
# 2.72 vs 2.75 m; see loss.cls_loss in teachers/train/config.py.
loss:
  cls_loss: cross_entropy
optim:
  epochs: 3
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
