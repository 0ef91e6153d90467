---
# Variant of hpa.yaml, not in the default kustomization (k8s/README.md says how to switch):
# scale on the per-pod queue depth (aquadepth_queue_depth, served by
# prometheus-adapter as a Pods metric) and on CPU; the HPA follows whichever asks for more
# pods. Queue depth reacts to a burst as soon as requests start waiting, before latency
# grows and before CPU (which saturates at 100 % of the limit) can say how far over capacity
# the pods are. CPU stays as a floor: with queues drained to zero by enough pods, the queue
# metric alone would scale down until they fill again.
# Same name as hpa.yaml on purpose: applying it replaces that HPA; two HPAs on one Deployment
# would fight over its replica count.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: aquadepth
  labels:
    app.kubernetes.io/name: aquadepth
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: aquadepth
  minReplicas: 2
  maxReplicas: 10
  metrics:
    # Jobs waiting per pod, averaged over pods. 4 is an eighth of AQUADEPTH_QUEUE_CAPACITY
    # (32): pods are added long before a queue is full and answers 503.
    - type: Pods
      pods:
        metric:
          name: aquadepth_queue_depth
        target:
          type: AverageValue
          averageValue: "4"
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
