# The archive service: the only component that opens the database; migrations, then serving.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: codesharp-archive
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: archive}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: archive}
  template:
    metadata:
      labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: archive}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, runAsNonRoot: true, seccompProfile: {type: RuntimeDefault}}
      containers:
        - name: archive
          image: codesharp-archive:0.1.0
          command: ["codesharp", "archive", "serve", "--host", "0.0.0.0", "--port", "8600"]
          env:
            - name: CODESHARP_DB_PASSWORD
              valueFrom: {secretKeyRef: {name: codesharp-secrets, key: db-password}}
            - name: CODESHARP_ARCHIVE_DB
              value: postgresql+psycopg://codesharp:$(CODESHARP_DB_PASSWORD)@codesharp-postgres:5432/codesharp
            - name: CODESHARP_ARCHIVE_TOKEN
              valueFrom: {secretKeyRef: {name: codesharp-secrets, key: archive-token}}
            - {name: CODESHARP_ARCHIVE_TRUSTED_HOSTS, value: "codesharp-archive,127.0.0.1,localhost"}
            - {name: CODESHARP_LOG_FORMAT, value: json}
          ports:
            - {name: http, containerPort: 8600}
          # From inside the pod, as the compose healthcheck: the Host header must be a trusted name.
          readinessProbe:
            exec:
              command: ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8600/readyz', timeout=3)"]
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec:
              command: ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8600/healthz', timeout=3)"]
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {memory: 1Gi}
          securityContext: {allowPrivilegeEscalation: false, readOnlyRootFilesystem: true, capabilities: {drop: [ALL]}}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: codesharp-archive
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: archive}
spec:
  selector: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: archive}
  ports:
    - {name: http, port: 8600, targetPort: http}
