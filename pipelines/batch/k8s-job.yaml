# Kubernetes Job running a whole pipeline from the image built by the repository's Dockerfile:
#   docker build -t registry.example.com/teachers:0.1.0 .
#   docker push registry.example.com/teachers:0.1.0
#   kubectl apply -f pipelines/batch/k8s-job.yaml
# The pipeline is resumable: if the pod is evicted, the Job's next pod skips finished stages
# and resumes training from the last epoch checkpoint on the persistent volume.
apiVersion: batch/v1
kind: Job
metadata:
  name: teachers-demo
spec:
  backoffLimit: 4
  template:
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsUser: 1000
        fsGroup: 1000
      containers:
        - name: teachers
          image: registry.example.com/teachers:0.1.0
          workingDir: /opt/teachers
          args: ["pipeline", "run", "pipelines/demo.yaml", "--workdir", "/runs/demo"]
          env:
            - name: TEACHERS_NO_PROGRESS
              value: "1"
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: teachers-runs
