# An ensemble member / baseline: the MISC architecture (goal -> completion -> refinement)
# trained without consistency or teacher targets. Laptop-CPU sized.
# The model is the one NGSIM val picked on 2026-12-24 (docs/studies/model-config.md,
# docs/studies/goal-anchor.md; 3 seeds per row, val only): the MISC heads on the MLP backbone
# with velocity inputs (brier-minFDE6 1.419 against today's VectorNet 1.551, Welch p = 0.027),
# the completion ending on its goal (1.298 against 1.419, p = 0.034), hidden 64 (128 was
# within noise at 2.2x the step time), 24 epochs (its best epochs 15, 16 and 24 of 24; 36
# epochs of hidden 128 gained nothing). Before: TPCN at hidden 64, 5.2x the step time
# (`bench/bench_train.py --models`, the demo's train windows, one thread, same run).
# 5 points per lane piece (10 before 2026-12-25): chosen on the demo's val traffic by the rule
# in pipelines/studies/demo-lane-points.yaml (docs/studies/demo-lane-points.md, 3 seeds):
# members and students within noise of 10 points on every metric, the students' training
# 1.39x the samples/s; on NGSIM val too (docs/studies/lane-points.md).
features:
  history_steps: 20
  future_steps: 30
  shift_steps: 1
  max_agents: 16
  max_lanes: 48
  lane_points: 5
model:
  backbone: mlp
  motion_input: velocity
  hidden_dim: 64
  lane_points: 5
  goal_anchored_completion: true
  # a constant-velocity prior on the mode scores (teachers/models/scorer.py), as in the NGSIM
  # study's base (pipelines/studies/ngsim-goal-ref.yaml) the model was chosen on
  kinematic_prior_m: 2.0
# cross_entropy instead of the paper's Huber on probabilities (the code default): on the
# demo's data (3 members, 4 epochs, same seeds) val minFDE1 5.95 m vs 8.17 m, minFDE6
# 2.72 vs 2.75 m; see loss.cls_loss in teachers/train/config.py.
loss:
  cls_loss: cross_entropy
  # softmin temperature 1 m, the NGSIM study base's (the model was chosen with it)
  cls_temperature_m: 1.0
optim:
  epochs: 24
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
