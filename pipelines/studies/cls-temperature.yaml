# Do the mode scores learn more with a sharper or a softer classification target?
# The scores are trained with cross-entropy against softmin(-FDE / temperature) over the modes.
# The NGSIM study uses 1 m with the constant-velocity prior, chosen on val from one seed; here
# the temperature sweeps over 5, 1 and 0.25 m (0.25 m is close to a one-hot winner) on its
# "goal + refinement" row, 3 seeds each. "t1.0" is that row itself (its checkpoints, evaluated
# here again); t5.0 and t0.25 train pipelines/studies/ngsim-goal-ref.yaml (that row's config)
# with the temperature changed.
# Checkpoints are chosen on val (best.pt by val brier-minFDE6). The temperature is chosen on val
# too. Test is read only for the chosen temperature against the study's 1 m.
#   teachers pipeline run pipelines/studies/cls-temperature.yaml --jobs 2
#   python bench/summarize_study.py runs/study-cls-temperature --baseline t1.0
# Needs the finished `teachers ablate pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim
# (its split, and its goal + refinement checkpoints for t1.0, which come last).
name: cls-temperature
workdir: runs/study-cls-temperature
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-goal-ref.yaml}
stages:
  - sweep: {temp: ["5.0", "0.25"], seed: [0, 1, 2]}
    stages:
      - name: train-t{temp}-s{seed}
        run: [train, --config, "{base}", --set, "loss.cls_temperature_m={temp}", --seed,
              "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume, --overwrite,
              --out, "{workdir}/runs/t{temp}-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/t{temp}-s{seed}"]
      - sweep: {split: [val, test]}
        stages:
          - name: eval-{split}-t{temp}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/t{temp}-s{seed}/best.pt", --shards,
                  "{data}/{split}-full", --max-shift, "1", --name, "t{temp}-s{seed}",
                  --out, "{workdir}/eval/{split}/t{temp}-s{seed}"]
            inputs: ["{workdir}/runs/t{temp}-s{seed}", "{data}/{split}-full"]
            outputs: ["{workdir}/eval/{split}/t{temp}-s{seed}"]
  - sweep: {seed: [0, 1, 2], split: [val, test]}
    stages:
      - name: eval-{split}-t1.0-s{seed}
        run: [evaluate, --checkpoint, "{ab}/runs/t3-goal-ref-s{seed}/best.pt", --shards,
              "{data}/{split}-full", --max-shift, "1", --name, "t1.0-s{seed}",
              --out, "{workdir}/eval/{split}/t1.0-s{seed}"]
        inputs: ["{ab}/runs/t3-goal-ref-s{seed}/best.pt", "{data}/{split}-full"]
        outputs: ["{workdir}/eval/{split}/t1.0-s{seed}"]
