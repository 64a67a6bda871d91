# The demo's pipeline as Kubernetes batch work, from the image built by the repository's
# Dockerfile:
#   docker build -t registry.example.com/teachers:0.1.0 . && docker push registry.example.com/teachers:0.1.0
#   kubectl apply -f pipelines/batch/k8s-job.yaml            # PVC + data Job + members + final
# Four objects share the volume `teachers-runs`:
#   1. teachers-data: simulates the train / val / test traffic;
#   2. teachers-members: an Indexed Job, one ensemble member per pod (JOB_COMPLETION_INDEX ->
#      `teachers ensemble-train --member-index`), 3 at a time; start it once teachers-data is
#      complete (`kubectl wait --for=condition=complete job/teachers-data`);
#   3. teachers-final: once every member is complete, records them (a re-run of ensemble-train
#      skips finished members), predicts, clusters, trains the student and evaluates.
# Every stage is resumable: an evicted pod's replacement skips finished work and resumes
# training from the last epoch checkpoint on the volume. Checked offline against the
# Kubernetes schema by tests/test_packaging.py (kubernetes-validate).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: teachers-runs
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: teachers-data
spec:
  backoffLimit: 4
  template:
    spec:
      restartPolicy: OnFailure
      securityContext: {runAsUser: 1000, fsGroup: 1000}
      containers:
        - name: teachers
          image: registry.example.com/teachers:0.1.0
          workingDir: /opt/teachers
          command: ["/bin/sh", "-c"]
          args:
            - >-
              teachers data simulate --seed 0 --duration 120 --network grid --out /runs/demo/data/train &&
              teachers data simulate --seed 1 --duration 40 --network grid --out /runs/demo/data/val &&
              teachers data simulate --seed 2 --duration 40 --network grid --out /runs/demo/data/test
          env:
            - {name: TEACHERS_NO_PROGRESS, value: "1"}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: teachers-runs}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: teachers-members
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      securityContext: {runAsUser: 1000, fsGroup: 1000}
      containers:
        - name: teachers
          image: registry.example.com/teachers:0.1.0
          workingDir: /opt/teachers
          args: ["ensemble-train", "--config", "pipelines/train/member.yaml", "--members", "3",
                 "--seeds", "0,1,2,3,4", "--lrs", "0.002", "--train", "/runs/demo/data/train",
                 "--val", "/runs/demo/data/val", "--out", "/runs/demo/ensemble",
                 "--set", "optim.epochs=6", "--member-index", "$(MEMBER_INDEX)"]
          env:
            - {name: TEACHERS_NO_PROGRESS, value: "1"}
            - name: MEMBER_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: "metadata.annotations['batch.kubernetes.io/job-completion-index']"
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "2", memory: 8Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: teachers-runs}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: teachers-final
spec:
  backoffLimit: 4
  template:
    spec:
      restartPolicy: OnFailure
      securityContext: {runAsUser: 1000, fsGroup: 1000}
      containers:
        - name: teachers
          image: registry.example.com/teachers:0.1.0
          workingDir: /opt/teachers
          args: ["pipeline", "run", "pipelines/demo.yaml", "--workdir", "/runs/demo"]
          env:
            - {name: TEACHERS_NO_PROGRESS, value: "1"}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: teachers-runs}
