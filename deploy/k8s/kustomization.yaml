# codesharp on Kubernetes with KubeRay (the operator and its CRDs installed first; see README):
#   kubectl create namespace codesharp
#   kubectl -n codesharp create secret generic codesharp-secrets \
#     --from-literal=archive-token="$(openssl rand -hex 32)" --from-literal=db-password="$(openssl rand -hex 16)"
#   kubectl apply -k deploy/k8s
# The RayJob starts the run once the RayCluster is ready; resubmitted (same jobId), it resumes it.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: codesharp
resources:
  - postgres.yaml
  - archive.yaml
  - runs-volume.yaml
  - raycluster.yaml
  - rayjob.yaml
