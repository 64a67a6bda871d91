# Issue 26, item 2: the model itself, chosen on NGSIM val. Today's model reads each step's motion
# as its displacement over 10 m (0.05 at 5 m/s and 10 Hz, beside positions of up to ~4 units),
# is VectorNet at hidden 32 (57,622 parameters, 13,680 in the backbone) and trains 12 epochs;
# the NGSIM study's goal + refinement runs all keep their last epoch (12 of 12 on 5 seeds, val
# brier-minFDE6 of runs/ablate-ngsim/runs/t3-goal-ref-s*/metrics.csv). This study varies,
# on the "goal + refinement" row (pipelines/studies/ngsim-goal-ref.yaml, today's model, loss and
# cosine schedule with 0.2 warm-up epochs and a 1% floor), 3 seeds each:
#   motion   model.motion_input: displacement (today) or velocity (m/s over
#            model.speed_scale_mps = 10, dt from each scenario's sample rate); "velfoc" also
#            adds the focal agent's last velocity to phi (model.focal_velocity_input)
#   width    model.hidden_dim 32 (today) or 64
#   depth    vectornet_subgraph_layers / vectornet_global_layers 2 / 1 (today) or 3 / 2 ("deep")
#   epochs   12 (today, {e_short}) or 24 ({e_long}); the cosine schedule spans each run's epochs
# Rows: disp-h32-e12 (today's model, the baseline) and vel-h32-e12; at 24 epochs disp-h32,
# vel-h32, velfoc-h32, vel-h64 and vel-h32-deep. Width and depth are tried with velocity inputs
# (the expected pick); if val picks displacement at 24 epochs, run them again with
# motion=displacement before choosing a width or depth.
# Added on 2026-12-24 while the first rows trained, before any result was read: the MLP
# backbone (model.backbone=mlp) at hidden 64 and 128, velocity inputs, 24 epochs; they run
# after the 12-epoch rows.
# Rule (stated before any run): the default becomes the one val picks: the lowest mean val
# brier-minFDE6 (the select metric) over the 3 seeds. Its best epochs (best.pt, the lowest val
# brier-minFDE6 of each run; summarize_study prints them) must not lie in the last fifth of its
# schedule (1-based epoch > 0.8 x epochs: 11-12 of 12, 20-24 of 24) on 2 or more of its seeds:
# if they do, train it longer (--var e_long=36, new workdir) and choose again. (Under cosine
# decay the last fifth runs at < 10% of the peak rate, so a late best epoch can also be the
# annealing; the e12 against e24 rows test the length directly.) Test is never read here.
#   teachers pipeline run pipelines/studies/model-config.yaml --jobs 2
#   python bench/summarize_study.py runs/study-model-config --baseline disp-h32-e12 --val-only
#   python bench/bench_train.py --models pipelines/studies/model-config.yaml --threads 1 \
#       --shards runs/ablate-ngsim/data/train-full --val-from runs/study-model-config
# Cost, an ESTIMATE (this study has not run): 21 runs. The NGSIM study's goal + refinement runs
# (runs/ablate-ngsim/runs/t3-goal-ref-s0..4, 2026-12-24, one thread, result.json train_s) trained
# 12 epochs in 160-869 s, median 274 s; `nice -n 15 bench/bench_train.py --models` (above, 10
# steps x 32 windows, best of 3 and of 5, 2026-12-24, load 4.0-6.5 on 2 cores) puts velocity
# inputs at 0.83-1.03x displacement's step time (no cost it can resolve: rows of one model
# differ by up to 20% within a run), h64 at 1.34-1.59x and deep at 1.47-1.54x; the estimate takes
# 1.6x and 1.5x. At 274 s per 12 epochs and ~30 s per val evaluation (a guess from
# the study's val + test evaluations of 69-82 s): the 6 runs of 12 epochs ~1.8k s, the 9 h32 runs
# of 24 epochs ~5.2k s, h64 ~2.7k s, deep ~2.6k s: ~12k s, 3.4 h of one core, ~1.7 h wall at
# --jobs 2 with both cores free (0.6x-3.2x that at the spread of the per-run times above).
# Run end to end once at tiny scale (2026-12-24: seeds [0], --var e_short=1 --var e_long=1,
# --var data= 96 train / 48 val windows of those splits; 14 stages, 11.5 min under nice -n 15).
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim
# (its data split only; no checkpoint of it is reused).
name: model-config
workdir: runs/study-model-config
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-goal-ref.yaml,
       e_short: "12", e_long: "24"}
stages:
  # today's schedule length: epochs {e_short}
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: disp-h32-e12, motion: displacement, focal: "false", hidden: "32",
             sub: "2", glob: "1"}
          - {variant: vel-h32-e12, motion: velocity, focal: "false", hidden: "32",
             sub: "2", glob: "1"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.motion_input={motion}", --set,
                  "model.focal_velocity_input={focal}", --set, "model.hidden_dim={hidden}",
                  --set, "model.vectornet_subgraph_layers={sub}", --set,
                  "model.vectornet_global_layers={glob}", --epochs, "{e_short}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume,
                  --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - &eval
            name: eval-val-{variant}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt",
                  --shards, "{data}/val-full", --max-shift, "0", --name, "{variant}-s{seed}",
                  --out, "{workdir}/eval/val/{variant}-s{seed}"]
            inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
  # The MLP backbone (teachers/models/mlp.py: the focal history as one flat vector, beside
  # pooled MLP codes of the neighbours and the lane points, under the same MISC heads), added
  # on 2026-12-24 while the rows above were training and before any of their results was read.
  # Velocity inputs, the longer schedule; hidden 64 and 128 (the example MLP's width).
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: mlp-h64-e24, hidden: "64"}
          - {variant: mlp-h128-e24, hidden: "128"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.backbone=mlp", --set,
                  "model.motion_input=velocity", --set, "model.hidden_dim={hidden}", --epochs,
                  "{e_long}", --seed, "{seed}", --train, "{data}/train-full", --val,
                  "{data}/val-full", --resume, --overwrite, --out,
                  "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - *eval
  # Augmentation (the paper's flip p=0.5 and global scale 0.8-1.25, on in every row above):
  # kept only where val keeps it. Added on 2026-12-24 after the MLP rows' val results were
  # read (the plain MLP of examples/, which trains without augmentation, still leads on val
  # minFDE6); val only, as every row here.
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: mlp-h64-noaug-e24, hidden: "64"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.backbone=mlp", --set,
                  "model.motion_input=velocity", --set, "model.hidden_dim={hidden}", --set,
                  "augment.enabled=false", --epochs, "{e_long}", --seed, "{seed}", --train,
                  "{data}/train-full", --val, "{data}/val-full", --resume, --overwrite, --out,
                  "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - *eval
  # the longer schedule: epochs {e_long} (the same stages, --epochs "{e_long}")
  # Cut on 2026-12-24 for compute, before any 24-epoch VectorNet result was read: only today's
  # model trained longer (disp-h32-e24) stays; vel-h32, velfoc-h32, vel-h64 and vel-h32-deep at
  # 24 epochs are dropped (velocity against displacement was within noise at 12 epochs). Width
  # is chosen among the MLP rows (h64, h128).
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: disp-h32-e24, motion: displacement, focal: "false", hidden: "32",
             sub: "2", glob: "1"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.motion_input={motion}", --set,
                  "model.focal_velocity_input={focal}", --set, "model.hidden_dim={hidden}",
                  --set, "model.vectornet_subgraph_layers={sub}", --set,
                  "model.vectornet_global_layers={glob}", --epochs, "{e_long}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume,
                  --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - *eval
  # The rule above, applied: the lowest mean val brier-minFDE6 so far is mlp-h128-e24, and its
  # best epochs lie in the last fifth of 24 on 2 or more seeds, so it trains again at 36 epochs
  # (added on 2026-12-24; the same stage as mlp-h128-e24 with --epochs 36). Its own best epochs
  # are checked the same way before it becomes a default.
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep:
          - {variant: mlp-h128-e36, hidden: "128"}
        stages:
          - name: train-{variant}-s{seed}
            run: [train, --config, "{base}", --set, "model.backbone=mlp", --set,
                  "model.motion_input=velocity", --set, "model.hidden_dim={hidden}", --epochs,
                  "36", --seed, "{seed}", --train, "{data}/train-full", --val,
                  "{data}/val-full", --resume, --overwrite, --out,
                  "{workdir}/runs/{variant}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
            outputs: ["{workdir}/runs/{variant}-s{seed}"]
          - *eval
