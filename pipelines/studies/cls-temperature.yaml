# Issue 12: do the mode scores learn more with a sharper classification target?
# The scores are trained with cross-entropy against softmin(-FDE / temperature) over the modes.
# At 5 m (the ablation's choice) that target is almost uniform. Here the temperature sweeps
# over 5, 1 and 0.25 m (0.25 m is close to a one-hot winner) on the "goal + refinement" row,
# 3 seeds each, on the ablation's NGSIM split.
# Checkpoints are chosen on val (best.pt by val brier-minFDE6). The temperature is chosen on val
# too. Test is read only for the chosen temperature against the 5 m baseline.
#   teachers pipeline run pipelines/studies/cls-temperature.yaml --jobs 2
#   python bench/summarize_study.py runs/study-cls-temperature
# Needs the split of `teachers ablate pipelines/ablations/ngsim.yaml` (its data stages) under
# runs/ablate-ngsim/data.
name: cls-temperature
workdir: runs/study-cls-temperature
vars: {data: runs/ablate-ngsim/data, base: pipelines/studies/ngsim-goal-ref.yaml}
stages:
  - sweep: {temp: ["5.0", "1.0", "0.25"], seed: [0, 1, 2]}
    stages:
      - name: train-t{temp}-s{seed}
        run: [train, --config, "{base}", --set, "loss.cls_temperature_m={temp}", --seed,
              "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --resume,
              --out, "{workdir}/runs/t{temp}-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/t{temp}-s{seed}"]
      - name: eval-val-t{temp}-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/t{temp}-s{seed}/best.pt", --shards,
              "{data}/val-full", --max-shift, "1", --name, "t{temp}-s{seed}",
              --out, "{workdir}/eval/val/t{temp}-s{seed}"]
        inputs: ["{workdir}/runs/t{temp}-s{seed}", "{data}/val-full"]
        outputs: ["{workdir}/eval/val/t{temp}-s{seed}"]
      - name: eval-test-t{temp}-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/t{temp}-s{seed}/best.pt", --shards,
              "{data}/test-full", --max-shift, "1", --name, "t{temp}-s{seed}",
              --out, "{workdir}/eval/test/t{temp}-s{seed}"]
        inputs: ["{workdir}/runs/t{temp}-s{seed}", "{data}/test-full"]
        outputs: ["{workdir}/eval/test/t{temp}-s{seed}"]
