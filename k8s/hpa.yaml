---
# Scale on CPU: inference is CPU-bound and every pod runs one session per CPU of its limit,
# so CPU utilisation is a direct measure of how much of a pod's capacity is in use. 70 % of
# the request leaves headroom for the time a new pod needs to start and warm up. For a metric
# that reacts to bursts before latency grows, see hpa-queue-depth.yaml (k8s/README.md).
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
  # Two pods, so that a node drain or a rollout never leaves the service without one.
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    # Add pods quickly (a full queue already answers 503), remove them slowly.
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
