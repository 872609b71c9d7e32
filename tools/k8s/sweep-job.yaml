# A sweep as a Kubernetes Indexed Job (README "Slurm and Kubernetes"): pod I runs shard I of
# `completions`, read by mm-sweep from JOB_COMPLETION_INDEX with the count in MM_SHARD_COUNT.
#
#   kubectl apply -f tools/k8s/reports-pvc.yaml -f tools/k8s/sweep-job.yaml
#   kubectl wait --for=condition=complete --timeout=6h job/mm-sweep
#   kubectl apply -f tools/k8s/merge-job.yaml
#
# The image is yours: one with mm's binaries on PATH and this repository's fixtures at /mm
# (e.g. built from a checkout with `cargo install --path .`). Keep `completions` and
# MM_SHARD_COUNT equal.
apiVersion: batch/v1
kind: Job
metadata:
  name: mm-sweep
  labels:
    app.kubernetes.io/name: mm-sweep
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  # Retries are per index: a crashed or evicted shard is run again (resuming its runs), at
  # most twice, without touching the other shards.
  backoffLimitPerIndex: 2
  podFailurePolicy:
    rules:
      # Exit 1 is the answer, not a failure of the machine: "limits broken" (its report is
      # written) — and exit 2, bad input, would fail the same way again. The index fails
      # at once, without retries.
      - action: FailIndex
        onExitCodes:
          containerName: mm-sweep
          operator: In
          values: [1, 2]
      # A pod taken away by the cluster (preemption, eviction, node drain) is retried without
      # counting against the index's backoff.
      - action: Ignore
        onPodConditions:
          - type: DisruptionTarget
            status: "True"
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mm-sweep
    spec:
      # Required by podFailurePolicy: a failed container fails its pod.
      restartPolicy: Never
      containers:
        - name: mm-sweep
          image: mm:latest
          workingDir: /mm
          env:
            - name: MM_SHARD_COUNT
              value: "4"
            - name: SHARD
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          command:
            - mm-sweep
            - fixtures/sweeps/robustness.toml
            - --no-record
            - --resume
            - /reports/shard-$(SHARD)
            - --report
            - /reports/reports/shard-$(SHARD).json
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
          volumeMounts:
            - name: reports
              mountPath: /reports
      volumes:
        - name: reports
          persistentVolumeClaim:
            claimName: mm-reports
