---
# Voluntary disruptions (node drains, upgrades) take at most one pod at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: aquadepth
  labels:
    app.kubernetes.io/name: aquadepth
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: aquadepth
  # A pod that is not Ready (stuck warming, failed model) serves nothing: let drains evict it.
  unhealthyPodEvictionPolicy: AlwaysAllow
