# Does bfloat16 autocast on the CPU (TrainConfig.amp, where the CPU has native
# bfloat16) train the same model faster? The demo's member config (pipelines/train/member.yaml:
# TPCN h64, whose step is bound by memory traffic) on the NGSIM split, 6 epochs, 1 thread per
# run, float32 ("fp32") against amp ("amp"), 3 seeds each. Run with --jobs 2 so the two
# variants of a seed train side by side under the same load: timing.csv's samples/s of the two
# then compare, and the loss curves (metrics.csv) and val metrics show whether amp changes what
# is learnt. Nothing is chosen here; test is not read.
#   teachers pipeline run pipelines/studies/cpu-amp.yaml --jobs 2
#   python bench/summarize_study.py runs/study-cpu-amp --baseline fp32 --splits val
# Needs the NGSIM split of `teachers ablate pipelines/ablations/ngsim.yaml` (its data stage).
name: cpu-amp
workdir: runs/study-cpu-amp
vars: {data: runs/ablate-ngsim/data, base: pipelines/train/member.yaml}
stages:
  - sweep: [{seed: 0, variant: fp32, amp: "false"}, {seed: 0, variant: amp, amp: "true"},
            {seed: 1, variant: fp32, amp: "false"}, {seed: 1, variant: amp, amp: "true"},
            {seed: 2, variant: fp32, amp: "false"}, {seed: 2, variant: amp, amp: "true"}]
    stages:
      - name: train-{variant}-s{seed}
        run: [train, --config, "{base}", --set, "amp={amp}", --set, "num_threads=1",
              --set, "optim.epochs=6", --seed, "{seed}", --train, "{data}/train-full",
              --val, "{data}/val-full", --resume, --overwrite, --out, "{workdir}/runs/{variant}-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full"]
        outputs: ["{workdir}/runs/{variant}-s{seed}"]
      - name: eval-val-{variant}-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/{variant}-s{seed}/best.pt", --shards,
              "{data}/val-full", --name, "{variant}-s{seed}",
              --out, "{workdir}/eval/val/{variant}-s{seed}"]
        inputs: ["{workdir}/runs/{variant}-s{seed}", "{data}/val-full"]
        outputs: ["{workdir}/eval/val/{variant}-s{seed}"]
