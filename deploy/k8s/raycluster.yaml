# The Ray cluster (KubeRay): a head that schedules no actors (the RayJob's driver runs on it)
# and two worker groups, CPU and GPU. The workers run the learner, the evaluators, the FM
# actors and the sandbox checks; their containers are hardened as in docker-compose.yml
# (non-root, no capabilities, read-only root, memory limit) with the sandbox seccomp profile,
# which every node must hold at /var/lib/kubelet/seccomp/codesharp/sandbox.json
# (deploy/seccomp/sandbox.json; why: deploy/seccomp/generate.py).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: codesharp
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: ray}
spec:
  rayVersion: "2.61.0"  # the version pyproject.toml pins, in every image
  authOptions: {mode: token}  # KubeRay makes the token and hands it to every node and the job submitter
  enableInTreeAutoscaling: false
  headGroupSpec:
    serviceType: ClusterIP  # dashboard and job API: kubectl port-forward svc/codesharp-head-svc 8265
    rayStartParams:
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
      disable-usage-stats: "true"
    template:
      spec:
        securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001, runAsNonRoot: true}
        containers:
          - name: ray-head
            image: codesharp-runtime:0.1.0
            env:
              - name: CODESHARP_ARCHIVE_TOKEN
                valueFrom: {secretKeyRef: {name: codesharp-secrets, key: archive-token}}
              - {name: CODESHARP_LOG_FORMAT, value: json}
            ports:
              - {name: gcs, containerPort: 6379}
              - {name: dashboard, containerPort: 8265}
              - {name: client, containerPort: 10001}
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {memory: 8Gi}
            securityContext: {allowPrivilegeEscalation: false, capabilities: {drop: [ALL]}}
            volumeMounts:
              - {name: runs, mountPath: /runs}
              - {name: cache, mountPath: /home/codesharp/.cache}
              - {name: shm, mountPath: /dev/shm}
        volumes:
          - name: runs
            persistentVolumeClaim: {claimName: codesharp-runs}
          - name: cache
            emptyDir: {}
          - name: shm
            emptyDir: {medium: Memory, sizeLimit: 2Gi}
  workerGroupSpecs:
    - groupName: cpu
      replicas: 1
      minReplicas: 1
      maxReplicas: 8
      rayStartParams:
        disable-usage-stats: "true"
      template:
        spec:
          securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001, runAsNonRoot: true}
          containers:
            - name: ray-worker
              image: codesharp-runtime:0.1.0
              env:
                - {name: CODESHARP_LOG_FORMAT, value: json}
              resources:
                requests: {cpu: "8", memory: 32Gi}
                limits: {memory: 32Gi}
              securityContext: &sandboxed
                allowPrivilegeEscalation: false
                readOnlyRootFilesystem: true
                capabilities: {drop: [ALL]}
                seccompProfile: {type: Localhost, localhostProfile: codesharp/sandbox.json}
                # The default AppArmor profile forbids the sandbox's tmpfs covers (as in compose).
                appArmorProfile: {type: Unconfined}
              volumeMounts: &worker-mounts
                - {name: tmp, mountPath: /tmp}
                - {name: cache, mountPath: /home/codesharp/.cache}
                - {name: shm, mountPath: /dev/shm}
          volumes: &worker-volumes
            - name: tmp
              emptyDir: {sizeLimit: 8Gi}
            - name: cache
              emptyDir: {}
            - name: shm
              emptyDir: {medium: Memory, sizeLimit: 4Gi}
    - groupName: gpu
      replicas: 0  # scale up where the cluster has NVIDIA GPUs (the learner takes one)
      minReplicas: 0
      maxReplicas: 4
      rayStartParams:
        disable-usage-stats: "true"
      template:
        spec:
          securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001, runAsNonRoot: true}
          containers:
            - name: ray-worker
              image: codesharp-runtime-gpu:0.1.0
              env:
                - {name: CODESHARP_LOG_FORMAT, value: json}
              resources:
                requests: {cpu: "8", memory: 48Gi, nvidia.com/gpu: "1"}
                limits: {memory: 48Gi, nvidia.com/gpu: "1"}
              securityContext: *sandboxed
              volumeMounts: *worker-mounts
          volumes: *worker-volumes
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
