# Joins the shards' reports of tools/k8s/sweep-job.yaml once it has finished (Kubernetes has
# no job dependencies: apply this after `kubectl wait` on the sweep). The merged summary.json,
# summary.csv and figures go to /reports/merged; the pod's log is the whole sweep's report and
# its exit status the whole sweep's (1: limits broken; 2: a shard is missing, named by index,
# or the reports are of different builds or inputs).
apiVersion: batch/v1
kind: Job
metadata:
  name: mm-sweep-merge
  labels:
    app.kubernetes.io/name: mm-sweep-merge
spec:
  completions: 1
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mm-sweep-merge
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: mm:latest
          workingDir: /mm
          command:
            - sh
            - -c
            - exec mm-sweep merge --out /reports/merged /reports/reports/shard-*.json
          volumeMounts:
            - name: reports
              mountPath: /reports
      volumes:
        - name: reports
          persistentVolumeClaim:
            claimName: mm-reports
