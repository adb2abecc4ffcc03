# The runs' directories (settings, checkpoints, TensorBoard logs, FM cache): where a
# resubmitted RayJob finds its run. Mounted by the Ray head, where Ray Jobs' drivers run.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: codesharp-runs
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: runs}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 50Gi}
