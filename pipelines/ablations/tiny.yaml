# Smoke test of `teachers ablate` (tests/test_ablate.py): every table section on tiny
# synthetic shards, given with --train/--val; a few seconds per run. Not a result.
name: tiny
workdir: runs/ablate-tiny
report: runs/ablate-tiny/RESULTS.md
figure: runs/ablate-tiny/fig4.png
data:
  commonroad: ""            # --train/--val give ready shard sets
seeds: [0, 1]
other_backbone: tpcn
ensemble:
  seeds: [0, 1, 2]
  lrs: [0.002]
  members: 3
teacher_numbers: [1, 6]
member_numbers: [1, 3]
matchings: [forward, bidirectional]
similarities: [fde]
max_shift: 2
inconsistency_scenarios: 8
cluster_restarts: 2
base:
  num_threads: 1
  features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 4, max_lanes: 8}
  model: {backbone: vectornet, hidden_dim: 16, num_heads: 2, grid_channels: 8,
          grid_extent_m: 16.0, voxel_size_m: 4.0}
  optim: {epochs: 1, batch_size: 8, lr: 0.002}
