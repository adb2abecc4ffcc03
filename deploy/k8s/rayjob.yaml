# The run, submitted as a Ray job to the RayCluster above. Its jobId is the Ray submission id:
# fixed, so the job is never submitted twice while it exists (KubeRay's submitter follows the
# running job instead), and a RayJob recreated after a failure resumes the run in
# /runs/k8s (--resume-if-exists) instead of starting a second one.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: codesharp-run
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: run}
spec:
  clusterSelector:
    ray.io/cluster: codesharp
  jobId: codesharp-k8s
  submissionMode: K8sJobMode
  entrypoint: >-
    codesharp run --json --resume-if-exists --run-dir /runs/k8s
    --archive-url http://codesharp-archive:8600 --preset demo
