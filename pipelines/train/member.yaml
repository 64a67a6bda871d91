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
  # softmin temperature 5 m: on NGSIM val (seed 0, 6 epochs) minFDE1 2.78-2.95 m over the
  # last three epochs against 3.15-3.68 m at 1 m (see pipelines/ablations/ngsim.yaml)
  cls_temperature_m: 5.0
optim:
  epochs: 3
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
