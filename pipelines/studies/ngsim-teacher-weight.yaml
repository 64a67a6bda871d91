# How much weight should the teachers get, and which modes should they pull, on the NGSIM
# study's model (since 2026-12-24)? Asked from val evidence only: on the demo's val traffic
# its student is within noise of its best member (README) and of its members as a group
# (docs/studies/demo-student.md). The teacher confidences c_j of a window sum to 1
# (teachers/cluster), so at `loss.teacher_weight` 1 the J = 6 teachers together weigh as
# much as the ground truth, each about 1/6 of it; and each teacher pulls its nearest mode,
# so several can pull one. Val only, 3 seeds each:
#   ttc       the study's "TTC alone" row itself (weight 1; its checkpoints, evaluated again)
#   goal-ref  its "+ refinement" row: the same recipe without teachers (checkpoints as above)
#   w3, w6    pipelines/studies/ngsim-ttc-mlp.yaml (= the TTC row's config), weight 3 and 6
#   hung      the same, the teachers of a window assigned one-to-one to the modes
#             (`loss.teacher_assignment: hungarian`)
#   teachers pipeline run pipelines/studies/ngsim-teacher-weight.yaml --jobs 2
#   python bench/summarize_study.py runs/study-ngsim-teacher-weight --baseline ttc --val-only
# Needs the finished `teachers ablate run pipelines/ablations/ngsim.yaml` under runs/ablate-ngsim.
name: ngsim-teacher-weight
workdir: runs/study-ngsim-teacher-weight
vars: {ab: runs/ablate-ngsim, data: runs/ablate-ngsim/data,
       base: pipelines/studies/ngsim-ttc-mlp.yaml}
stages:
  - sweep: {seed: [0, 1, 2]}
    stages:
      - sweep: {w: ["3", "6"]}
        stages:
          - name: train-w{w}-s{seed}
            run: [train, --config, "{base}", --set, "loss.teacher_weight={w}", --seed,
                  "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --targets,
                  "{ab}/targets/train-N10-J6", --resume, --overwrite, --out,
                  "{workdir}/runs/w{w}-s{seed}"]
            inputs: ["{base}", "{data}/train-full", "{data}/val-full",
                     "{ab}/targets/train-N10-J6"]
            outputs: ["{workdir}/runs/w{w}-s{seed}"]
          - name: eval-val-w{w}-s{seed}
            run: [evaluate, --checkpoint, "{workdir}/runs/w{w}-s{seed}/best.pt", --shards,
                  "{data}/val-full", --max-shift, "1", --name, "w{w}-s{seed}",
                  --out, "{workdir}/eval/val/w{w}-s{seed}"]
            inputs: ["{workdir}/runs/w{w}-s{seed}", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/w{w}-s{seed}"]
      - name: train-hung-s{seed}
        run: [train, --config, "{base}", --set, "loss.teacher_assignment=hungarian", --seed,
              "{seed}", --train, "{data}/train-full", --val, "{data}/val-full", --targets,
              "{ab}/targets/train-N10-J6", --resume, --overwrite, --out,
              "{workdir}/runs/hung-s{seed}"]
        inputs: ["{base}", "{data}/train-full", "{data}/val-full", "{ab}/targets/train-N10-J6"]
        outputs: ["{workdir}/runs/hung-s{seed}"]
      - name: eval-val-hung-s{seed}
        run: [evaluate, --checkpoint, "{workdir}/runs/hung-s{seed}/best.pt", --shards,
              "{data}/val-full", --max-shift, "1", --name, "hung-s{seed}",
              --out, "{workdir}/eval/val/hung-s{seed}"]
        inputs: ["{workdir}/runs/hung-s{seed}", "{data}/val-full"]
        outputs: ["{workdir}/eval/val/hung-s{seed}"]
      - sweep: {row: [ttc, goal-ref]}
        stages:
          - name: eval-val-{row}-s{seed}
            run: [evaluate, --checkpoint, "{ab}/runs/t3-{row}-s{seed}/best.pt", --shards,
                  "{data}/val-full", --max-shift, "1", --name, "{row}-s{seed}",
                  --out, "{workdir}/eval/val/{row}-s{seed}"]
            inputs: ["{ab}/runs/t3-{row}-s{seed}/best.pt", "{data}/val-full"]
            outputs: ["{workdir}/eval/val/{row}-s{seed}"]
