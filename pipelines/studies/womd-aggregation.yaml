# K-means or NMS for the teachers, chosen on val by what the data is judged
# by. The teachers are scored as predictions on val (`teachers evaluate --targets`, one row
# per aggregation); on WOMD the rows carry the official mAP, soft mAP and miss rate beside
# minFDE, and the choice is the higher val mAP (elsewhere the lower val brier-minFDE6):
#   teachers pipeline run pipelines/studies/womd-aggregation.yaml
#   python bench/choose_aggregation.py runs/womd-aggregation/eval/val/metrics.json
# then cluster the train predictions with the chosen --method for the student.
# The defaults run end to end on ../shared/data/womd-sample: one record, 3 tracks to predict,
# used as train AND val with members of 1 epoch, so it checks the plumbing and nothing else;
# for a real choice pass the WOMD splits and real members, e.g.
#   --var train_source=/data/womd/training --var val_source=/data/womd/validation \
#   --var members=10 --var member_epochs=30 --var hidden_dim=64
name: womd-aggregation
workdir: runs/womd-aggregation
vars:
  train_source: ../shared/data/womd-sample
  val_source: ../shared/data/womd-sample
  members: 2
  member_epochs: 1
  hidden_dim: 16
  J: 6
  nms_threshold_m: 2.5
stages:
  - name: import-train
    run: [data, import, womd, "{train_source}", --out, "{workdir}/data/train"]
    outputs: ["{workdir}/data/train"]
  - name: import-val
    run: [data, import, womd, "{val_source}", --out, "{workdir}/data/val"]
    outputs: ["{workdir}/data/val"]
  # WOMD's 11 observed steps (1.1 s) and 80 to predict (8 s) at 10 Hz.
  - name: ensemble-train
    run: [ensemble-train, --config, pipelines/train/member.yaml, --members, "{members}",
          --seeds, "0,1,2,3,4,5,6,7,8,9", --lrs, "0.002", --train, "{workdir}/data/train",
          --val, "{workdir}/data/val", --out, "{workdir}/ensemble", --jobs, "1",
          --set, "optim.epochs={member_epochs}", --set, "features.history_steps=11",
          --set, "features.future_steps=80", --set, "model.hidden_dim={hidden_dim}"]
    inputs: [pipelines/train/member.yaml, "{workdir}/data/train", "{workdir}/data/val"]
    outputs: ["{workdir}/ensemble"]
  - name: predict-val
    run: [predict, --ensemble, "{workdir}/ensemble", --shards, "{workdir}/data/val",
          --out, "{workdir}/predictions/val", --jobs, "1", --overwrite]
    inputs: ["{workdir}/ensemble", "{workdir}/data/val"]
    outputs: ["{workdir}/predictions/val"]
  - name: cluster-kmeans
    run: [cluster, --predictions, "{workdir}/predictions/val", --J, "{J}", --method, kmeans,
          --out, "{workdir}/targets/val-kmeans", --overwrite]
    inputs: ["{workdir}/predictions/val"]
    outputs: ["{workdir}/targets/val-kmeans"]
  - name: cluster-nms
    run: [cluster, --predictions, "{workdir}/predictions/val", --J, "{J}", --method, nms,
          --nms-threshold-m, "{nms_threshold_m}", --out, "{workdir}/targets/val-nms",
          --overwrite]
    inputs: ["{workdir}/predictions/val"]
    outputs: ["{workdir}/targets/val-nms"]
  - name: evaluate-val
    run: [evaluate, --ensemble, "{workdir}/ensemble", --targets, "{workdir}/targets/val-kmeans",
          --targets, "{workdir}/targets/val-nms", --shards, "{workdir}/data/val",
          --max-shift, "0", --out, "{workdir}/eval/val"]
    inputs: ["{workdir}/ensemble", "{workdir}/targets/val-kmeans", "{workdir}/targets/val-nms",
             "{workdir}/data/val"]
    outputs: ["{workdir}/eval/val"]
summary: ["{workdir}/eval/val/metrics.md"]
