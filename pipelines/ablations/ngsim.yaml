# The paper's ablations (Table 3, Table 4, teacher number J, ensemble size N, Fig. 4) on
# recorded traffic: NGSIM US-101 / Lankershim / Peachtree as CommonRoad XML, split by recording
# group into train / val / test. Every choice (best epoch by val brier-minFDE6, best member) is
# made on val; every table is on test. Run (resumable; re-run until it reports every row):
#   teachers ablate pipelines/ablations/ngsim.yaml --workdir runs/ablate-ngsim --jobs 2
#
# Sized for about 80 min of wall time on 2 CPU cores: vectornet hidden 32, 10 epochs, all
# train windows. Table 5 (a second backbone, tpcn: ~4x the cost per run) is left out at this
# scale (other_backbone: ""), and Table 4 keeps the FDE similarity only.
# A GPU-scale run: model.hidden_dim 128 and backbone tpcn, optim.epochs 36, other_backbone
# vectornet, matchings/similarities as in the paper, base.device: cuda, num_threads: 0,
# inconsistency_scenarios: 0.
name: NGSIM (CommonRoad), CPU scale
workdir: runs/ablate-ngsim
report: docs/RESULTS.md
figure: docs/fig4_inconsistency.png
data:
  commonroad: ../shared/data/ngsim-commonroad
  workers: 2
  val_fraction: 0.2         # of the 39 recording groups: 8 val
  test_fraction: 0.2        # 8 test, never used for a choice; 23 train
  # Chosen before any training, from window counts per group alone: the only seed of 0-199
  # that keeps the largest recording (USA_Lanker-2, 47% of all windows) in train, puts every
  # Peachtree window (252, an arterial with intersections) in test, and gives train >= 70%
  # and val and test >= 14% of the windows each (6553 / 1369 / 1332). Seed 0 would put
  # Lanker-2 in test (58% test, 24% train).
  split_seed: 156
  train_scenarios: 0        # all windows of each split
  val_scenarios: 0
  test_scenarios: 0
seeds: [0, 1, 2]            # every row of Tables 3, 4 and J
other_backbone: ""          # Table 5 left out at CPU scale (see above)
ensemble:                   # the teachers: MISC without TTC (paper), seed x lr grid
  seeds: [0, 1, 2, 3, 4]
  lrs: [0.002, 0.001]
  members: 10
  overrides: {loss.temporal: true, loss.spatial: true}
teacher_numbers: [1, 3, 6]  # J study; TTC rows use the largest
member_numbers: [1, 3, 5, 10]
member_draws: 3
matchings: [forward, bidirectional, hungarian]
similarities: [fde]
max_shift: 5                # Fig. 4: s = 1..5 (the import keeps 5 extra future steps)
inconsistency_scenarios: 300
cluster_restarts: 10
base:                       # every run: this TrainConfig plus the row's overrides
  device: cpu               # cuda for a GPU run
  num_threads: 1            # one torch thread per job (--jobs jobs at once)
  select_metric: brier_min_fde_6
  features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16,
             max_lanes: 48}
  model: {backbone: vectornet, hidden_dim: 32, num_heads: 4, scorer: joint}
  # softmin temperature 5 m, not 1 m: on val (seed 0, 6 epochs, goal + refinement) minFDE1
  # 2.78-2.95 m over the last three epochs against 3.15-3.68 m, minFDE6 0.97-1.01 vs 1.05-1.28
  loss: {cls_loss: cross_entropy, cls_temperature_m: 5.0}
  optim: {epochs: 10, batch_size: 32, lr: 0.002, warmup_epochs: 0.2}
  augment: {enabled: true}
