apiVersion: apiextensions.k8s.io/v1
kind: CustomResourceDefinition
metadata:
  name: rayjobs.ray.io
spec:
  group: ray.io
  names: {kind: RayJob, listKind: RayJobList, plural: rayjobs, singular: rayjob}
  scope: Namespaced
  versions:
    - name: v1
      served: true
      storage: true
      schema:
        openAPIV3Schema:
          type: object
          required: [spec]
          properties:
            apiVersion: {type: string}
            kind: {type: string}
            metadata: {type: object}
            spec:
              type: object
              properties:
                entrypoint: {type: string}
                jobId: {type: string}
                runtimeEnvYAML: {type: string}
                metadata: {type: object, additionalProperties: {type: string}}
                clusterSelector: {type: object, additionalProperties: {type: string}}
                rayClusterSpec: {type: object, x-kubernetes-preserve-unknown-fields: true}
                submissionMode: {type: string, enum: [K8sJobMode, HTTPMode, InteractiveMode, SidecarMode]}
                submitterPodTemplate: {type: object, x-kubernetes-preserve-unknown-fields: true}
                submitterConfig:
                  type: object
                  properties:
                    backoffLimit: {type: integer, format: int32}
                entrypointNumCpus: {type: number}
                entrypointNumGpus: {type: number}
                entrypointResources: {type: string}
                activeDeadlineSeconds: {type: integer, format: int32, minimum: 1}
                backoffLimit: {type: integer, format: int32, minimum: 0}
                ttlSecondsAfterFinished: {type: integer, format: int32, minimum: 0}
                shutdownAfterJobFinishes: {type: boolean}
                suspend: {type: boolean}
                managedBy: {type: string}
                deletionStrategy: {type: object, x-kubernetes-preserve-unknown-fields: true}
