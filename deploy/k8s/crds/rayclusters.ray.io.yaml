apiVersion: apiextensions.k8s.io/v1
kind: CustomResourceDefinition
metadata:
  name: rayclusters.ray.io
spec:
  group: ray.io
  names: {kind: RayCluster, listKind: RayClusterList, plural: rayclusters, singular: raycluster}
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
              required: [headGroupSpec]
              properties:
                rayVersion: {type: string}
                suspend: {type: boolean}
                managedBy: {type: string}
                enableInTreeAutoscaling: {type: boolean}
                headServiceAnnotations: {type: object, additionalProperties: {type: string}}
                authOptions:
                  type: object
                  properties:
                    mode: {type: string, enum: [disabled, token]}
                autoscalerOptions:
                  type: object
                  x-kubernetes-preserve-unknown-fields: true
                gcsFaultToleranceOptions:
                  type: object
                  x-kubernetes-preserve-unknown-fields: true
                headGroupSpec:
                  type: object
                  required: [template]
                  properties:
                    serviceType: {type: string, enum: [ClusterIP, NodePort, LoadBalancer]}
                    enableIngress: {type: boolean}
                    headService: {type: object, x-kubernetes-preserve-unknown-fields: true}
                    rayStartParams: {type: object, additionalProperties: {type: string}}
                    template: {type: object, x-kubernetes-preserve-unknown-fields: true}
                workerGroupSpecs:
                  type: array
                  items:
                    type: object
                    required: [groupName, template]
                    properties:
                      groupName: {type: string, maxLength: 63}
                      suspend: {type: boolean}
                      replicas: {type: integer, format: int32, minimum: 0}
                      minReplicas: {type: integer, format: int32, minimum: 0}
                      maxReplicas: {type: integer, format: int32, minimum: 0}
                      idleTimeoutSeconds: {type: integer, format: int32}
                      numOfHosts: {type: integer, format: int32, minimum: 1}
                      rayStartParams: {type: object, additionalProperties: {type: string}}
                      scaleStrategy:
                        type: object
                        properties:
                          workersToDelete: {type: array, items: {type: string}}
                      template: {type: object, x-kubernetes-preserve-unknown-fields: true}
