# The archive's database. To use an external PostgreSQL instead, leave this file out of
# kustomization.yaml and point CODESHARP_ARCHIVE_DB in archive.yaml at it.
apiVersion: v1
kind: Service
metadata:
  name: codesharp-postgres
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: database}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: database}
  ports:
    - {name: postgres, port: 5432, targetPort: 5432}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: codesharp-postgres
  labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: database}
spec:
  serviceName: codesharp-postgres
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: database}
  template:
    metadata:
      labels: {app.kubernetes.io/name: codesharp, app.kubernetes.io/component: database}
    spec:
      securityContext: {runAsUser: 999, runAsGroup: 999, fsGroup: 999, runAsNonRoot: true}
      containers:
        - name: postgres
          image: postgres:16
          env:
            - {name: POSTGRES_USER, value: codesharp}
            - {name: POSTGRES_DB, value: codesharp}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: codesharp-secrets, key: db-password}}
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}
          ports:
            - {name: postgres, containerPort: 5432}
          readinessProbe:
            exec: {command: ["pg_isready", "-U", "codesharp", "-d", "codesharp"]}
            periodSeconds: 5
          livenessProbe:
            exec: {command: ["pg_isready", "-U", "codesharp", "-d", "codesharp"]}
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 2Gi}
          securityContext: {allowPrivilegeEscalation: false, capabilities: {drop: [ALL]}}
          volumeMounts:
            - {name: pgdata, mountPath: /var/lib/postgresql/data}
  volumeClaimTemplates:
    - metadata:
        name: pgdata
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}
