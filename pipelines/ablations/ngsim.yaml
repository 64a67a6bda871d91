# The paper's ablations (Tables 3-5, teacher number J, ensemble size N, Fig. 4) on recorded
# highway traffic: NGSIM US-101 / I-80 / Lankershim / Peachtree as CommonRoad XML, split into
# train/val by recording group. Run:
#   teachers ablate pipelines/ablations/ngsim.yaml --workdir runs/ablate-ngsim --jobs 2
# Sized for ~45 min of wall time on 2 shared CPU cores (measured: vectornet hidden 32 with
# temporal + spatial consistency ~0.07 s per batch of 32 on one thread; tpcn ~0.20 s).
#
# A bigger run: raise data.train_scenarios / val_scenarios (0 = all ~7.5k / ~1.7k windows),
# optim.epochs (the paper trains 36+), model.hidden_dim (64-128), switch the main backbone to
# tpcn (other_backbone: vectornet), set base.device: cuda (one GPU per job; keep --jobs at the
# number of GPUs) and num_threads: 0, and inconsistency_scenarios: 0.
name: NGSIM (CommonRoad), CPU scale
workdir: runs/ablate-ngsim
report: docs/RESULTS.md
figure: docs/fig4_inconsistency.png
data:
  commonroad: ../shared/data/ngsim-commonroad
  workers: 2
  train_scenarios: 3000     # evenly spaced subset of the ~7.5k train windows (0: all)
  val_scenarios: 500        # evenly spaced subset of the ~1.7k val windows (0: all)
seeds: [0, 1, 2]            # headline rows; every other row uses the first seed
other_backbone: tpcn        # Table 5's second backbone (vectornet is the main one, for speed)
ensemble:                   # the teachers: MISC without TTC, seed x lr grid (seeds outer)
  seeds: [0, 1, 2, 3, 4]
  lrs: [0.002, 0.001]
  members: 10
teacher_numbers: [1, 3, 6]  # J study; TTC rows use the largest
member_numbers: [1, 3, 5, 10]
max_shift: 5                # Fig. 4: s = 1..5 (the import keeps 5 extra future steps)
inconsistency_scenarios: 300
cluster_restarts: 10
base:                       # every run: this TrainConfig plus the row's overrides
  device: cpu               # cuda for a GPU run
  num_threads: 1            # one torch thread per job (--jobs jobs at once)
  features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16,
             max_lanes: 48}
  model: {backbone: vectornet, hidden_dim: 32, num_heads: 4}
  optim: {epochs: 8, batch_size: 32, lr: 0.002, warmup_epochs: 0.2}
  augment: {enabled: true}
