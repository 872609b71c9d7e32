# The volume the shards write their reports (and --resume state) to and the merge reads:
# ReadWriteMany, since the shards' pods may run on different nodes. Size it for the
# recordings if the sweep keeps them (robustness.toml: ~1 MB per run); --no-record needs
# a few kB per run.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mm-reports
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
