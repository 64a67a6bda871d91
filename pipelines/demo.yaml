# The README's main job (`make demo`): SUMO-simulated junction traffic, a handful of small
# members, weighted k-means teacher targets, a MISC student, and one table of
# baseline (members) vs ensemble (teacher targets as predictions) vs student.
# Choices (every best epoch, the best member the student is tested against) are made on the
# val traffic; the table is on test traffic, a third simulation seed that no stage looks at
# before `evaluate`. The members' and the student's model is the one NGSIM val chose
# (pipelines/train/member.yaml); the student's teachers are assigned one-to-one to its modes
# (pipelines/train/student.yaml); members train 48 epochs and the student 72, and each model's score
# temperature is fitted on val (evaluate --calibrate-on), all chosen on val; 5 points per lane
# piece (docs/studies/demo-lane-points.md). Sized for 10 minutes on 2 CPU cores with the venv
# installed: 553 s on 2026-12-25 (53bb991), against 655 s and 629 s for the 10-point demo
# just before and after it on the same machine (0.86x); at 10 points it had taken 373-1021 s
# on the machines of 2026-12-24/25 (the README says how it was measured).
name: demo
workdir: runs/demo
vars:
  train_seconds: 120      # simulated seconds of training traffic (3,268 windows)
  val_seconds: 40         # simulated seconds of validation traffic, another seed
  test_seconds: 40        # simulated seconds of held-out test traffic, a third seed
  members: 3
  member_epochs: 48      # chosen on val (pipelines/studies/demo-epochs.yaml): 24 and 36
                         # stopped the members and students while val still fell
  student_epochs: 72     # chosen on val (pipelines/studies/demo-student-epochs.yaml): val
                         # brier-minFDE6 0.992 against 1.051 at 48 (p = 0.012)
  J: 6
stages:
  - name: simulate-train
    run: [data, simulate, --seed, "0", --duration, "{train_seconds}", --network, grid,
          --out, "{workdir}/data/train"]
    outputs: ["{workdir}/data/train"]
  - name: simulate-val
    run: [data, simulate, --seed, "1", --duration, "{val_seconds}", --network, grid,
          --out, "{workdir}/data/val"]
    outputs: ["{workdir}/data/val"]
  - name: simulate-test
    run: [data, simulate, --seed, "2", --duration, "{test_seconds}", --network, grid,
          --out, "{workdir}/data/test"]
    outputs: ["{workdir}/data/test"]
  # --separate: 3 TPCN members on 2 cores train faster as 2 jobs than as one batched group on
  # one core (measured idle with the TPCN members used before 2026-12-24: 110 s per epoch
  # batched for the 3, against 38 s per member-epoch separately; the step is compute-bound;
  # not measured again for the MLP members). Batching pays where members outnumber the cores.
  # --jobs 3, one job per member although the machine has 2 cores: the third member does not
  # wait for a free core alone at the end, and each member trains on one thread either way,
  # so the weights are the same bytes (checked 2026-12-24, 48 epochs: 209 s at 3 jobs against
  # 262 s at 2, one after the other on the same machine, 0.80x). The 3 MLP members batched in
  # one process were slower still (32 of 48 epochs in about 6.5 min).
  - name: ensemble-train
    run: [ensemble-train, --config, pipelines/train/member.yaml, --members, "{members}",
          --seeds, "0,1,2,3,4", --lrs, "0.002", --train, "{workdir}/data/train",
          --val, "{workdir}/data/val", --out, "{workdir}/ensemble", --jobs, "3", --separate,
          --set, "optim.epochs={member_epochs}"]
    inputs: [pipelines/train/member.yaml, "{workdir}/data/train", "{workdir}/data/val"]
    outputs: ["{workdir}/ensemble"]
  - name: predict-train
    run: [predict, --ensemble, "{workdir}/ensemble", --shards, "{workdir}/data/train",
          --out, "{workdir}/predictions/train", --jobs, "2", --overwrite]
    inputs: ["{workdir}/ensemble", "{workdir}/data/train"]
    outputs: ["{workdir}/predictions/train"]
  - name: predict-test
    run: [predict, --ensemble, "{workdir}/ensemble", --shards, "{workdir}/data/test",
          --out, "{workdir}/predictions/test", --jobs, "2", --overwrite]
    inputs: ["{workdir}/ensemble", "{workdir}/data/test"]
    outputs: ["{workdir}/predictions/test"]
  - name: cluster-train
    run: [cluster, --predictions, "{workdir}/predictions/train", --J, "{J}",
          --out, "{workdir}/targets/train", --overwrite]
    inputs: ["{workdir}/predictions/train"]
    outputs: ["{workdir}/targets/train"]
  - name: cluster-test
    run: [cluster, --predictions, "{workdir}/predictions/test", --J, "{J}",
          --out, "{workdir}/targets/test", --overwrite]
    inputs: ["{workdir}/predictions/test"]
    outputs: ["{workdir}/targets/test"]
  - name: student
    run: [train, --config, pipelines/train/student.yaml, --train, "{workdir}/data/train",
          --val, "{workdir}/data/val", --targets, "{workdir}/targets/train",
          --out, "{workdir}/student", --resume, --overwrite,
          --set, "optim.epochs={student_epochs}"]
    inputs: [pipelines/train/student.yaml, "{workdir}/data/train", "{workdir}/data/val",
             "{workdir}/targets/train"]
    outputs: ["{workdir}/student"]
  - name: evaluate
    run: [evaluate, --ensemble, "{workdir}/ensemble", --checkpoint, "{workdir}/student/best.pt",
          --targets, "{workdir}/targets/test", --shards, "{workdir}/data/test",
          --baseline, cv, --baseline-val, "{workdir}/data/val",
          --calibrate-on, "{workdir}/data/val", --max-shift, "3", --out, "{workdir}/report"]
    inputs: ["{workdir}/ensemble", "{workdir}/student", "{workdir}/targets/test",
             "{workdir}/data/test", "{workdir}/data/val"]
    outputs: ["{workdir}/report/metrics.json"]
  - name: plot
    run: [plot, auto, --shards, "{workdir}/data/test",
          --predictions, "{workdir}/predictions/test", --targets, "{workdir}/targets/test",
          --checkpoint, "{workdir}/student/best.pt", --out, "{workdir}/report/scenario.png"]
    inputs: ["{workdir}/predictions/test", "{workdir}/targets/test", "{workdir}/student"]
    outputs: ["{workdir}/report/scenario.png"]
  - name: report
    run: [report, "{workdir}/ensemble", --student, "{workdir}/student",
          --eval, "{workdir}/report", --shards, "{workdir}/data/test",
          --predictions, "{workdir}/predictions/test", --targets, "{workdir}/targets/test",
          --out, "{workdir}/report"]
    inputs: ["{workdir}/ensemble", "{workdir}/student", "{workdir}/report/metrics.json",
             "{workdir}/data/test", "{workdir}/predictions/test", "{workdir}/targets/test"]
    outputs: ["{workdir}/report/index.html", "{workdir}/report/img"]
summary: ["{workdir}/report/metrics.md", "{workdir}/report/scenario.png",
          "{workdir}/report/metrics.json", "{workdir}/report/index.html"]
