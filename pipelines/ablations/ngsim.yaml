# The paper's ablations (Table 3, Table 4, teacher number J, ensemble size N, Fig. 4) on
# recorded traffic: NGSIM US-101 / Lankershim / Peachtree as CommonRoad XML, split into
# train / val / test so that no vehicle sits in two splits (files that share a vehicle, found
# by its motion, are one group; groups are split per site). Every choice (best epoch by val brier-minFDE6, best member) is
# made on val; every table is on test. Run (resumable; re-run until it reports every row):
#   teachers ablate run pipelines/ablations/ngsim.yaml --workdir runs/ablate-ngsim --jobs 2
#
# Sized for 2 CPU cores: the model NGSIM val picked on 2026-12-24 (the MISC heads on the MLP
# backbone with velocity inputs, hidden 64, the completion ending on its goal, every stage-1
# output an offset from the constant-velocity path, 24 epochs; docs/studies/model-config.md,
# goal-anchor.md and cv-offsets.md) with the four changes val picked on 2026-12-25 (the
# offsets from the mean of the last 5 displacements, the best epoch among epochs 13-24, 5
# points per lane piece, each row's seeds and the members trained as batches; the first
# note), all train windows, 43 training runs and 10 members. Cost (the Setup section of
# docs/RESULTS.md has the measured wall time of the run it describes): the run of 2026-12-25
# took 84 min of stage time on 2 cores (members 14 min, the 11 batched rows 70 min), on a
# machine where the demo (`make demo`, 5 points per lane piece) took 553 s the same day; the
# run of 2026-12-24 (one run per job, 10 points) took 165.6 min where the 10-point demo took
# 373 s. The outside rows' MLP runs (examples/simple_forecaster/self_distill.py, below) took
# another 10 min on one core that day. Time the machine with the demo before starting it in
# a session; it is resumable (`teachers pipeline status runs/ablate-ngsim/ablate/pipeline.yaml`
# shows where it stands). Batched runs are not bit-equal to runs trained alone.
# Table 5 (a second backbone) is left out at this scale
# (other_backbone: ""), and
# Table 4 keeps the FDE similarity only.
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
  val_fraction: 0.2         # of each site's windows
  test_fraction: 0.2        # never used for a choice
  # Groups by shared vehicles (the import's default since 2026-12-23): 137 files in 59
  # groups; 54 of the 80 US-101 files are one group (about 30 s of one recording cut into
  # overlapping pieces), which goes to train. Of 64 stratified draws from the seed the import
  # keeps the one whose splits look most alike on observed covariates (site shares, focal
  # speed at the last history step, share under 2 m/s; since 2026-12-24). Measured at this
  # seed: 7138 / 1191 / 925 windows; median focal speed 10.7 / 7.0 / 7.3 m/s, 32 / 42 / 35 %
  # under 2 m/s; USA_Lanker 37 / 79 / 90 %; and bench/check_split_leaks.py finds no val or
  # test focal vehicle in a train file and no test one in a val file. (The seed was chosen
  # for the earlier split by file name, from window counts alone.)
  split_seed: 156
  train_scenarios: 0        # all windows of each split
  val_scenarios: 0
  test_scenarios: 0
seeds: [0, 1, 2]            # every row of Tables 3, 4 and J
headline_seeds: [3, 4]      # and the headline rows (baseline, + refinement, + spatial, TTC
                            # alone, full MISC) over 5 seeds
batch_seeds: true          # each row's seeds and the members trained as batches
other_backbone: ""          # Table 5 left out at CPU scale (see above)
ensemble:                   # the teachers: seed x lr grid of the base config
  seeds: [0, 1, 2, 3, 4]
  lrs: [0.002, 0.001]
  members: 10
  # goal + refinement without consistency (the paper trains its members with temporal and
  # spatial consistency): the recipe val picked, see notes
  overrides: {}
teacher_numbers: [1, 3, 6]  # J study; TTC rows use the largest
member_numbers: [1, 3, 5, 10]
member_draws: 3
matchings: [forward, bidirectional, hungarian]
similarities: [fde]
max_shift: 5                # Fig. 4: s = 1..5 (the import keeps 5 extra future steps)
inconsistency_scenarios: 0    # Fig. 4 on every test window
cluster_restarts: 10
# The diagnosis (issue "A forecaster that beats constant velocity and the plain MLP", item 1;
# `teachers ablate diagnose CONFIG` evaluates these for a finished study and trains nothing).
# Outside rows: the plain MLP of examples/simple_forecaster with its default constant-velocity
# offsets (chosen on val, docs/studies/mlp-cv-offsets.md), its forecasts of each split as
# prediction shard sets, one per seed (seeds 0-4 at lr 0.001, the learning rate whose members
# have the lower mean val brier-minFDE6 there: 1.288 against 1.297 at 0.002, within noise,
# p = 0.67; made by
#   python -m examples.simple_forecaster.self_distill \
#       --out runs/examples/simple-forecaster/self-distill-cv
# on this study's data). Changing them changes no run of this study.
outside_rows:
  MLP (examples/simple_forecaster):
    val:
      - runs/examples/simple-forecaster/self-distill-cv/pred/val/s0-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/val/s1-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/val/s2-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/val/s3-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/val/s4-lr0.001
    test:
      - runs/examples/simple-forecaster/self-distill-cv/pred/test/s0-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/test/s1-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/test/s2-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/test/s3-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/test/s4-lr0.001
    train:
      - runs/examples/simple-forecaster/self-distill-cv/pred/train/s0-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/train/s1-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/train/s2-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/train/s3-lr0.001
      - runs/examples/simple-forecaster/self-distill-cv/pred/train/s4-lr0.001
fit_check_scenarios: 1191   # train windows of the fit check (evenly spaced; = the val size)
base:                       # every run: this TrainConfig plus the row's overrides
  device: cpu               # cuda for a GPU run
  num_threads: 1            # one torch thread per job (--jobs jobs at once)
  select_metric: brier_min_fde_6
  select_from_fraction: 0.5 # the best epoch among the last half (docs/studies/checkpoint-selection.md)
  features: {history_steps: 20, future_steps: 30, shift_steps: 1, max_agents: 16,
             max_lanes: 48, lane_points: 5}
  # the constant-velocity prior on the mode scores (2 m) and softmin targets at 1 m: chosen on
  # val (goal + refinement, seed 0, 6 epochs), see notes
  # the MISC heads on the MLP backbone, velocity inputs, hidden 64, the completion ending on
  # its goal: chosen on val (see notes)
  # every stage-1 output an offset from the constant-velocity path: chosen on val
  # (docs/studies/cv-offsets.md)
  model: {backbone: mlp, motion_input: velocity, hidden_dim: 64, num_heads: 4,
          scorer: joint, kinematic_prior_m: 2.0, goal_anchored_completion: true,
          constant_velocity_offsets: true, constant_velocity_steps: 5, lane_points: 5}
  # temporal consistency at weight 1 (every row that has it): chosen on val by the rule in
  # notes (pipelines/studies/temporal-weight.yaml, 5 seeds); Hungarian matching: chosen on
  # val (docs/studies/tc-variants.md)
  loss: {cls_loss: cross_entropy, cls_temperature_m: 1.0, temporal_weight: 1.0,
         matching: hungarian}
  # learning rate 0.001: chosen on val from this study's own members (docs/studies/member-lr.md)
  optim: {epochs: 24, batch_size: 32, lr: 0.001, warmup_epochs: 0.2}
  augment: {enabled: true}
notes:
  - "This run (2026-12-25) is the config of the 2026-12-24 run with four changes, each chosen on
    val after that run by a rule written before its own runs (test not read): the
    constant-velocity offsets from the mean of the last 5 displacements
    (model.constant_velocity_steps 5, docs/studies/cv-steps.md: + refinement's val
    inconsistency at s=1 0.211 -> 0.178 m, p = 0.037, minFDE6 within noise, +0.036, p =
    0.20); the best epoch chosen among the last half of the schedule, epochs 13-24
    (select_from_fraction 0.5, docs/studies/checkpoint-selection.md: held-out val
    brier-minFDE6 -0.010, p = 0.036, minFDE6 -0.020, p = 0.016); 5 points per lane piece
    instead of 10 (features.lane_points and model.lane_points, docs/studies/lane-points.md:
    within noise on every metric, 1.35x the training samples/s); and each row's seeds and
    the members trained as batches (batch_seeds, for speed: about 1.17x of the training per
    epoch, not bit-equal to separate runs). Every other choice is the 2026-12-24 run's, made
    as the notes below say."
  - "The 2026-12-24 run trained every row on the model NGSIM val picked (each choice on val,
    3 seeds per variant, Welch p < 0.05 against the row before it; test not read). The MISC
    heads on the MLP backbone with velocity inputs at hidden 64 and 24 epochs: val
    brier-minFDE6 1.419 against 1.551 for the VectorNet h32 12-epoch model of the earlier run
    (p = 0.027; hidden 128 within noise at 2.2x the step time, 36 epochs gained nothing,
    docs/studies/model-config.md). The completion ending on its goal
    (model.goal_anchored_completion): 1.298 against 1.419 (p = 0.034), mode spread 5.06
    against 3.90 m (p = 0.006; docs/studies/goal-anchor.md); the baseline row has no goal and
    so no anchor. Every stage-1 output an offset from the constant-velocity path
    (model.constant_velocity_offsets, every row): on the previous run's val windows the
    baseline's minFDE1 2.184 -> 1.938 (p = 0.004; constant velocity 2.101), goal + refinement
    within noise on every metric (docs/studies/cv-offsets.md). Temporal consistency with Hungarian matching: of six variants, the one that
    cut val inconsistency at s=1 (p = 0.003) without costing minFDE6 (p = 0.074;
    docs/studies/tc-variants.md). The members are goal + refinement without consistency:
    on val no temporal-consistency variant beat that row on minFDE6 or brier-minFDE6
    (docs/studies/tc-variants.md) and spatial consistency was within noise of temporal alone
    in the earlier run, whose paper-recipe members scored worse as predictions than one goal +
    refinement model. The learning rate of every row, 0.001, was read from the previous run's
    members (seed x lr grid, goal + refinement, without the constant-velocity offsets) by a
    rule written before the last of them finished: val brier-minFDE6 1.180 ± 0.038 at 0.001 against 1.315 ± 0.042 at 0.002 (5
    members each, Welch p < 0.001; docs/studies/member-lr.md); the members keep their grid. At
    0.001 the previous run's best epochs were 19-24 of 24 under the cosine schedule; goal +
    refinement at 36 epochs gained nothing on val (brier-minFDE6 +0.002, p = 0.91; best epochs
    23-27 of 36, docs/studies/cv-offsets.md), so every row keeps 24. The notes below are the earlier runs' and chose what this run keeps
    (the scorer, the kinematic prior, the softmin temperature, the temporal weight, the
    teacher loss)."
  - "Mode scorer: `joint` (every mode attends over the scene feature and the other modes) is the
    design the issue asks for, not a pick from a sweep. An exploratory check made before this
    split existed (seed-0 train/val split, whose val groups USA_Peach-2, USA_US101-13 and
    USA_US101-7 are test groups here; goal + refinement, 8 epochs, seed 0, softmin 1 m) gave at
    its last epoch minFDE1 2.53 / minFDE6 0.880 / brier-minFDE6 1.537 for `joint` against
    2.77 / 0.982 / 1.660 for `linear`; both put about 1/6 on the best mode (brier-minFDE6 -
    minFDE6 0.66 and 0.68)."
  - "(An earlier 2026-12-16 study, superseded by the kinematic prior below.) Softmin temperature 5 m instead of 1 m: on this split's val windows (goal + refinement,
    seed 0, 6 epochs) minFDE1 2.78-2.95 m over the last three epochs against 3.15-3.68 m at
    1 m, minFDE6 0.97-1.01 against 1.05-1.28 m; brier-minFDE6 - minFDE6 0.67 either way."
  - "(An earlier 2026-12-16 study, the study before the kinematic prior.) Why the scores sit at chance, measured after the members were trained, on val only:
    `python bench/probe_mode_scores.py --checkpoint runs/ablate-ngsim/ensemble/m02-seed1-lr2e-03/best.pt
    --fit runs/ablate-ngsim/data/train-full --eval runs/ablate-ngsim/data/val-full` (the best
    member by val brier-minFDE6; 4,000 fit / 1,369 val scenarios). At 5 m the softmin targets
    are almost uniform (entropy 1.731 against log 6 = 1.792), so the scorer learns almost
    nothing: p(best mode) 0.167, top-1 is the best mode 17.1% of the time, (1 - p_best)^2
    0.693, FDE of the top-1 mode 3.03 m. A fresh MLP fitted to the frozen outputs with the
    same targets does no better (0.181, 25.4%, 0.672, 3.45 m). The plain frequency with which
    each mode slot is the best one on the fit set does better than both: 0.219, 29.3%, 0.636
    and 2.51 m. The goal head's slots keep their roles across scenes, and that prior is what
    the scores should learn first: `model.mode_prior` adds it (not used in this run)."
  - "Kinematic prior and a 1 m softmin temperature, chosen on val before this run. Found
    first on val with the 10-epoch goal + refinement model of the previous study (seed 0):
    ranking its modes by how close each ends to the constant-velocity extrapolation of the
    last observed step, with no fitting at all, beats its learned scores: (1 - p_best)^2 0.594
    against 0.676, top-1 FDE 2.45 m against 2.77 m, top-1 is the best mode 28.7% against
    26.0% of the time. Learned probes on frozen outputs fitted on train did worse on val
    (0.635-0.670): what they learn on the training recordings does not carry over, the
    kinematic rule does. So `model.kinematic_prior_m` adds that rule's logits (2 m scale,
    the rule's best on val) with a learned weight, and the scorer learns a residual. Then,
    goal + refinement, seed 0, 6 epochs, last epoch on val (minFDE6 / brier-minFDE6 /
    minFDE1 / margin): softmin 5 m without the prior 0.969 / 1.642 / 2.947 / 0.673; 5 m with
    it 1.047 / 1.670 / 2.481 / 0.623; 1 m with it 1.062 / 1.619 / 2.413 / 0.557; 1 m without
    it 1.080 / 1.749 / 3.207 / 0.669. The best brier-minFDE6 (the selection metric) is 1 m
    with the prior, so every run of this study uses it. One seed: the minFDE6 cost of the
    sharper targets (about 0.1 m) is a lead to check over seeds, not a verdict."
  - "Even that prior leaves brier-minFDE6 - minFDE6 at 0.64: with six modes spread over the
    plausible futures no mode is the best one half of the time, so the target of <= 0.25
    (p_best >= 0.5) would need fewer, collapsed modes at the cost of minFDE6. The paper's own
    Argoverse test row has 1.756 - 1.135 = 0.62."
  - "Temporal consistency weight 0.25 instead of 1, for the members and every row with
    temporal consistency, chosen on val before this run (`pipelines/studies/temporal-weight.yaml`
    on the previous study's split and data, 3 seeds, goal + refinement + temporal, 12 epochs).
    Rule (stated after the val numbers were read; test was never read for 0.25): the lowest
    val brier-minFDE6 among the weights that keep at least half of weight 1's cut in val
    temporal inconsistency at s=1 (weight 0 keeps none and is not eligible). Val (minFDE6 / brier-minFDE6 / inconsistency s=1): weight 0
    0.899 / 1.520 / 0.215; 0.25 0.900 / 1.539 / 0.189 (59% of the cut); 1 0.926 / 1.593 /
    0.171. Weight 1 cost 13% test minFDE6 in the previous study, and the members, trained with
    it, were the teachers' weak point."
  - "After this run (the 2026-12-16 study), on val only: `pipelines/studies/temporal-weight.yaml` re-run
    with this run's checkpoints for weights 0 and 0.25 and weight 1 trained beside them gives
    minFDE6 0.889 / 0.941 / 0.941 and inconsistency at s=1 0.204 / 0.297 ± 0.181 / 0.174. Seed
    2 of weight 0.25 picks its epoch 5 (val brier-minFDE6 1.541 against 1.544 at epoch 12) and
    is both worse and less consistent. By the rule above val would now pick weight 1: the
    choice of 0.25 did not hold up, and the next run of this study should take it again."
  - "2026-12-19, val only, 5 seeds (`pipelines/studies/temporal-weight.yaml` now trains seeds 3-4
    of weights 0 and 0.25 from pipelines/studies/ngsim-{goal-ref,temporal}.yaml beside this
    run's seeds 0-2): minFDE6 0.920 / 0.936 / 0.950, brier-minFDE6 1.524 / 1.545 / 1.604,
    inconsistency at s=1 0.210 / 0.257 ± 0.140 / 0.175 for weights 0 / 0.25 / 1. Weight 1
    cuts 0.035; half of that needs <= 0.193, and weight 0.25 has 0.188-0.205 on four seeds
    (median 0.196) and 0.507 on seed 2. So the rule picks weight 1, on any of these readings;
    by brier-minFDE6 alone val picks weight 0. So this run (2026-12-19) uses weight 1: the
    members and every row with temporal consistency were trained again, and everything made
    from the members (predictions, targets, every TTC row); the 9 rows without temporal
    consistency or teachers were retrained too, because the unused weight is in their configs,
    and gave the same numbers as at the 2026-12-16 study."
  - "After this run (2026-12-20), on val only, the three parts of the teachers' loss that the
    issue asks about, each on the \"TTC alone\" row (this run's checkpoints) against the same
    config with one part changed, 3 seeds each, trained on this run's targets: the teacher
    classification term (`pipelines/studies/teacher-cls.yaml`; brier-minFDE6 1.516 ± 0.021
    with it, 1.526 ± 0.006 without), weighting the k-means by the members' scores
    (`pipelines/studies/member-weighting.yaml`; 1.516 against 1.520 ± 0.025 with every
    trajectory weighted equally) and the teacher weight (`pipelines/studies/teacher-weight.yaml`;
    1.516 at the paper's 1, 1.524 ± 0.020 at 0.5, 1.525 ± 0.021 at 0.25). Val keeps the
    paper's choice in all three, each within noise, so none of them hurts and this run
    keeps them; the pages are docs/studies/*.md, where test is read for the chosen variant
    only."
  - "After the 2026-12-24 run, on val only, on the \"TTC alone\" row of that run (its
    checkpoints, and pipelines/studies/ngsim-ttc-mlp.yaml, the same config, trained on this
    run's targets; 3 seeds each; `pipelines/studies/ngsim-teacher-weight.yaml`,
    docs/studies/ngsim-teacher-weight.md): minFDE6 / brier-minFDE6 0.702 ± 0.010 /
    1.208 ± 0.014 at teacher weight 1, 0.716 / 1.237 at 3 (within noise), 0.738 / 1.266 at 6
    (brier worse, p = 0.035), and 0.690 / 1.199 with the teachers of a window assigned
    one-to-one to the modes (`loss.teacher_assignment: hungarian`; within noise, p = 0.17 and
    0.35); the same recipe without teachers (+ refinement) has 0.712 / 1.202. No change beats
    weight 1 and the paper's assignment with p < 0.05, so that run and this one keep them. On the demo's
    SUMO traffic, whose members' modes spread twice as far on val (10.9 m against 4.6 m for
    + refinement here), the
    one-to-one assignment cut the student's val minFDE6 by 20 %
    (docs/studies/demo-student.md), and the demo's student uses it."
  - "After the 2026-12-24 run, on val only, what was tried for the temporal target: on
    the '+ temporal' row (that run's checkpoints as weight 1, 3 seeds each) Hungarian
    temporal consistency at weights 2 and 4 (pipelines/studies/tc-weight.yaml) and with a
    loss linear over almost every gap, loss.temporal_beta_m 0.1 instead of the Huber
    transition at 1 m, at weights 1 and 0.25 (pipelines/studies/tc-beta.yaml). None cuts
    the val inconsistency at s=1 below weight 1's 0.178 m (0.178-0.202), and weights 2 and
    4 and the linear loss at weight 1 cost minFDE6 (+0.11 to +0.21 m, p = 0.009-0.039), so
    this config keeps weight 1 at 1 m (docs/studies/tc-weight.md, tc-beta.md). Constant
    velocity on the same val windows moves by 0.211 m at s=1, as much as + refinement
    without consistency (0.211); Fig. 4 below carries its test row. Then (2026-12-25) the
    constant-velocity offsets from the mean of the last 5 displacements
    (model.constant_velocity_steps, pipelines/studies/cv-steps.yaml): + refinement 0.211 ->
    0.178 m (p = 0.037), its accuracy means worse within noise (minFDE6 +0.036, p = 0.20),
    and temporal consistency on top of them 0.151 m, 15 % below that row (p = 0.038), the
    same share it cuts here. By that study's rule the next run of this file takes n = 5
    (docs/studies/cv-steps.md); the 2026-12-24 run had n = 1, this run has n = 5."
  - "After the 2026-12-24 run (on 2026-12-25), on val only, which epoch a run keeps: one J = 3 run kept
    epoch 5 of 24, a dip of its val brier-minFDE6 (1.156 against 1.22-1.23 at its last
    epochs) at val minFDE1 2.05 m (1.88-1.94 later), and one 'TTC alone' run epoch 9.
    bench/checkpoint_selection.py lets a rule choose on one half of the val vehicles and
    scores it on the other, over the 25 runs of the rows with 5 seeds: the lowest val
    brier-minFDE6 among epochs 13-24 beats every-epoch selection on held-out brier-minFDE6
    (-0.010, paired p = 0.036) and minFDE6 (-0.020, p = 0.016); the last epoch alone has the
    better minFDE1 (-0.070, p < 0.001) but not brier-minFDE6 (+0.012, p = 0.057). By its rule
    the next run of this file takes select_from_fraction 0.5
    (docs/studies/checkpoint-selection.md); the 2026-12-24 run chose among every epoch, this
    run among epochs 13-24."
  - "Score temperature: every run and member is also scored with its mode probabilities
    tempered by a temperature fitted on val (`teachers ablate run-one --calibrate-on val`, as
    `teachers evaluate --calibrate-on` does); tempering keeps the modes' ranks, so only
    brier-minFDE6 moves, and the tables show it in the column 'brier-minFDE6, T on val'. On
    the run before the constant-velocity offsets every row gained 0.03-0.13 by it
    (docs/studies/ngsim-score-temperature.md)."
