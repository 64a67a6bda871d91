# The student: the members' model (pipelines/train/member.yaml, chosen on NGSIM val) trained
# with Teacher-Target Constraints: the ground truth plus the J weighted teacher targets.
# Temporal and spatial consistency are off: on NGSIM val every temporal-consistency variant
# cost minFDE6 or brier-minFDE6 (docs/studies/tc-variants.md) and spatial consistency was
# within noise (docs/RESULTS.md); `--set loss.temporal=true --set loss.spatial=true` gives
# the paper's full MISC.
# The teachers of a window are assigned one-to-one to the modes (loss.teacher_assignment:
# hungarian) instead of each pulling its nearest mode (the paper's): chosen on the demo's val
# traffic (docs/studies/demo-student.md, 3 seeds, by the rule in
# pipelines/studies/demo-student.yaml): minFDE6 0.693 ± 0.024 against 0.863 ± 0.027 at the
# paper's assignment (Welch p = 0.001), brier-minFDE6 1.181 against 1.210 (within noise,
# p = 0.38), the scores less sure (brier-minFDE6 - minFDE6 0.488 against 0.347, p = 0.005).
# On NGSIM val it was within noise of the paper's (docs/studies/ngsim-teacher-weight.md), so
# the NGSIM study keeps that one.
# 5 points per lane piece, as the members (pipelines/train/member.yaml,
# docs/studies/demo-lane-points.md).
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
  kinematic_prior_m: 2.0
loss:
  cls_loss: cross_entropy
  cls_temperature_m: 1.0
  temporal: false
  matching: bidirectional
  similarity: fde
  spatial: false
  teacher: true
  # The teachers act on trajectories and goals only, scores learn from the ground truth
  # (the paper loops the classification over all J+1 targets too): on the demo's data,
  # seed 0, 4 epochs: val minFDE1 6.33 vs 7.50 m, minFDE6 2.72 vs 2.74 m.
  teacher_cls: false
  teacher_assignment: hungarian
optim:
  epochs: 24
  batch_size: 32
  lr: 0.002
  warmup_epochs: 0.2
augment:
  enabled: true
